"""How long the viewer takes to build and update the point cloud of large surfel maps.

For maps of N surfels (synthetic, random positions / labels) it times, on the server side:
  from_map   SurfelMap (torch) -> numpy arrays (what LiveView does per refresh)
  subset     uniform random display subset down to the cap
  colours    colours of the drawn points for each colour mode
  build      MapCloud.set_surfels: subset + colours + add_point_cloud (float16), no client
  delivered  the same with one websocket client connected (viser's own protocol): from the call
             until the last byte of the cloud has reached the client (transfer over localhost; the
             browser's GPU upload is not included)
  recolour   switching the colour mode (colours only, same points) until delivered

and prints each as seconds and as a ratio to the baseline 'copy' (np.copy of the position array,
the least work any display of N surfels does). Run:

    .venv/bin/python bench/bench_viewer.py [--sizes 1000000 3000000 5000000] [--cap 1500000]

``--meshing`` instead compares the export's two surface reconstructions (Poisson with trimming,
ball pivoting) on the demo scene (two boxes on a floor, 2 cm surfels, with and without 4 mm noise;
truth: the noise-free surface sampled every 4 mm) and, with ``--tum DIR`` (a TUM RGB-D folder with
associations.txt and groundtruth.txt), on a surfel-like cloud of 5 of its frames fused with the
ground-truth poses (1 cm voxels, normals towards the camera; truth: the cloud itself):
accuracy = distance of mesh samples to the truth, completeness = truth points within 5 mm / 1 cm of
the mesh, boundary edges (holes) and connected pieces. Time is reported relative to ball pivoting.
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import threading
import time

import numpy as np
import torch


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def synthetic_map(n: int, seed: int = 0):
    from objectfusion.export.demo_scene import to_surfel_map
    from objectfusion.run_folder.read import SurfelArrays

    rng = np.random.default_rng(seed)
    s = SurfelArrays(
        position=rng.uniform(-4, 4, (n, 3)).astype(np.float32),
        normal=np.tile(np.array([0, 0, 1], np.float32), (n, 1)),
        color=rng.uniform(0, 1, (n, 3)).astype(np.float32),
        radius=np.full(n, 0.005, np.float32),
        confidence=rng.uniform(0, 30, n).astype(np.float32),
        semantic_class=rng.integers(-1, 80, n).astype(np.int32),
        semantic_instance=rng.integers(0, 50, n).astype(np.int32),
    )
    return to_surfel_map(s)


class Listener:
    """A bare viser websocket client that records when bytes arrive."""

    def __init__(self, port: int) -> None:
        import viser
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                          open_timeout=30)
        self.arrivals: list[tuple[float, int]] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for msg in self.ws:
                with self._lock:
                    self.arrivals.append((time.perf_counter(), len(msg)))
        except Exception:
            pass

    def wait_quiet(self, since: float, min_bytes: int, quiet_s: float = 1.0, timeout_s: float = 120.0) -> float:
        """Seconds from ``since`` to the last arrival once ``min_bytes`` arrived and then nothing for ``quiet_s``."""
        end = time.perf_counter() + timeout_s
        while time.perf_counter() < end:
            time.sleep(0.05)
            with self._lock:
                after = [(t, n) for t, n in self.arrivals if t >= since]
            if sum(n for _, n in after) >= min_bytes and time.perf_counter() - after[-1][0] > quiet_s:
                return after[-1][0] - since
        raise TimeoutError("the point cloud did not arrive")

    def close(self) -> None:
        self.ws.close()


def timeit(fn, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def mesh_quality(mesh, truth_points: np.ndarray) -> dict:
    """Accuracy / completeness / holes of a SurfelMesh against truth points (metres)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    tm = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices),
                                   o3d.utility.Vector3iVector(mesh.faces.astype(np.int32)))
    acc, _ = cKDTree(truth_points).query(np.asarray(tm.sample_points_uniformly(200_000).points))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(tm))
    comp = scene.compute_distance(o3d.core.Tensor(truth_points.astype(np.float32))).numpy()
    f = mesh.faces
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    return {"acc_mean_mm": acc.mean() * 1e3, "acc_p95_mm": np.quantile(acc, 0.95) * 1e3,
            "complete_5mm_%": np.mean(comp < 0.005) * 100, "complete_1cm_%": np.mean(comp < 0.01) * 100,
            "boundary_edges_%": np.mean(count == 1) * 100,
            "pieces": len(np.asarray(tm.cluster_connected_triangles()[1]))}


def tum_cloud(folder: str, frames=(0, 50, 100, 150, 200)):
    """A surfel-like cloud: TUM frames back-projected with ground-truth poses, 1 cm voxels."""
    from pathlib import Path

    import cv2
    import open3d as o3d

    from objectfusion.run_folder.read import SurfelArrays
    from surfels.trajectory import read_tum_trajectory

    d = Path(folder)
    assoc = [ln.split() for ln in open(d / "associations.txt") if ln.strip() and not ln.startswith("#")]
    gts, gtp = read_tum_trajectory(d / "groundtruth.txt")
    intr = o3d.camera.PinholeCameraIntrinsic(640, 480, 517.3, 516.5, 318.6, 255.3)
    cloud = o3d.geometry.PointCloud()
    for k in frames:
        _, rgb_path, t_depth, depth_path = assoc[k]
        rgb = cv2.cvtColor(cv2.imread(str(d / rgb_path)), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(d / depth_path), cv2.IMREAD_UNCHANGED)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(rgb), o3d.geometry.Image(depth), depth_scale=5000.0, depth_trunc=3.0,
            convert_rgb_to_intensity=False)
        pcd = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(0.03, 30))
        pcd.orient_normals_towards_camera_location(np.zeros(3))
        pcd.transform(gtp[np.argmin(np.abs(gts - float(t_depth)))])
        cloud += pcd
    cloud = cloud.voxel_down_sample(0.01)
    p = np.asarray(cloud.points, dtype=np.float32)
    return SurfelArrays(p, np.asarray(cloud.normals, np.float32), np.asarray(cloud.colors, np.float32),
                        np.full(len(p), 0.008, np.float32), np.ones(len(p), np.float32))


def bench_meshing(tum: str | None) -> None:
    from objectfusion.export.config import MeshingConfig
    from objectfusion.export.demo_scene import demo_surfels
    from objectfusion.export.meshing import mesh_surfels

    truth, _ = demo_surfels(spacing=0.004)
    cases = [(f"demo, noise {n * 1e3:.0f} mm", demo_surfels(spacing=0.02, noise_m=n, seed=1)[0], truth.position)
             for n in (0.0, 0.004)]
    if tum:
        cloud = tum_cloud(tum)
        cases.append(("TUM fr1/xyz, 5 frames", cloud, cloud.position))
    for name, surfels, truth_points in cases:
        print(f"\n{name}: {len(surfels):,} surfels")
        times = {}
        for method in ("ball_pivoting", "poisson"):
            t = time.perf_counter()
            mesh = mesh_surfels(surfels, MeshingConfig(method=method))
            times[method] = time.perf_counter() - t
            q = mesh_quality(mesh, truth_points)
            print(f"  {method:14s} {len(mesh.faces):8,} faces  time {times[method] / times['ball_pivoting']:5.1f} x BPA"
                  f" ({times[method]:.1f} s)  " + "  ".join(f"{k} {v:.1f}" for k, v in q.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 3_000_000, 5_000_000])
    ap.add_argument("--cap", type=int, default=1_500_000, help="ViewerConfig.max_display_points")
    ap.add_argument("--meshing", action="store_true", help="compare the export's mesh reconstructions instead")
    ap.add_argument("--tum", default=None, help="with --meshing: a TUM RGB-D folder for the real-data case")
    args = ap.parse_args()
    torch.set_num_threads(2)
    if args.meshing:
        print(f"machine: {os.cpu_count()} CPU cores (shared)")
        bench_meshing(args.tum)
        return

    import viser

    from objectfusion.run_folder.read import SurfelArrays
    from objectfusion.viewer.colors import COLOR_MODES, surfel_colors
    from objectfusion.viewer.config import ViewerConfig
    from objectfusion.viewer.layers import MapCloud, display_subset

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores (shared), "
          f"viser {viser.__version__}; display cap {args.cap:,} points, float16 positions")
    config = ViewerConfig(max_display_points=args.cap)
    for n in args.sizes:
        m = synthetic_map(n)
        arrays = SurfelArrays.from_map(m)
        base = timeit(lambda: np.copy(arrays.position))
        rows = [("copy (baseline)", base)]
        rows.append(("from_map", timeit(lambda: SurfelArrays.from_map(m), 2)))
        idx = display_subset(n, args.cap)
        rows.append(("subset", timeit(lambda: display_subset(n, args.cap), 2)))
        shown = arrays if idx is None else arrays.subset(idx)
        for mode in COLOR_MODES:
            rows.append((f"colours {mode}", timeit(lambda: surfel_colors(shown, mode), 2)))

        server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
        cloud = MapCloud(server, config)
        rows.append(("build (no client)", timeit(lambda: cloud.set_surfels(arrays), 2)))
        listener = Listener(server.get_port())
        time.sleep(1.5)  # let the scene replay to the new client finish
        payload = len(shown) * (3 * 2 + 3)  # float16 xyz + uint8 rgb
        t0 = time.perf_counter()
        cloud.set_surfels(arrays)
        build = time.perf_counter() - t0
        rows.append(("delivered: build", build))
        rows.append(("delivered: to client", listener.wait_quiet(t0, payload)))
        t0 = time.perf_counter()
        cloud.set_mode("class")
        rows.append(("recolour: call", time.perf_counter() - t0))
        rows.append(("recolour: to client", listener.wait_quiet(t0, len(shown) * 3)))
        listener.close()
        server.stop()

        print(f"\nN = {n:,} surfels, {len(shown):,} drawn ({len(shown) * 9 / 1e6:.1f} MB to send)")
        for name, t in rows:
            print(f"  {name:22s} {t:8.3f} s   {t / base:8.1f} x copy")


if __name__ == "__main__":
    main()

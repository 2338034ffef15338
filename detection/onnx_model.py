"""Locating bundled model files (package data) and opening onnxruntime sessions."""

from __future__ import annotations

import importlib.resources
from pathlib import Path
from typing import Optional


def bundled_model_file(filename: str) -> Path:
    """Path of a file shipped in ``detection/models`` (installed as package data)."""
    ref = importlib.resources.files("detection").joinpath("models", filename)
    # A regular (or editable) install keeps package data as plain files, so the resource is a
    # real path that onnxruntime can open directly.
    path = Path(str(ref))
    if not path.is_file():
        raise FileNotFoundError(f"bundled model file {filename!r} not found at {path}: the detection "
                                "package was installed without its models/ data (pass model_path=)")
    return path


def read_labels(path: Path) -> list[str]:
    """One class name a line (blank lines ignored)."""
    return [line.strip() for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]


def execution_providers(device: str = "auto") -> list[str]:
    """onnxruntime providers for ``device`` auto | cpu | cuda (CUDA first when available)."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    if device == "cpu":
        return ["CPUExecutionProvider"]
    if device == "cuda":
        if "CUDAExecutionProvider" not in available:
            raise RuntimeError(f"device='cuda' asked but onnxruntime has no CUDAExecutionProvider "
                               f"(available: {available}); install onnxruntime-gpu")
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    if device != "auto":
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {device!r}")
    return (["CUDAExecutionProvider"] if "CUDAExecutionProvider" in available else []) + ["CPUExecutionProvider"]


def open_session(model_path: Path, device: str = "auto", threads: Optional[int] = None, spin: bool = False):
    """An onnxruntime InferenceSession for ``model_path`` (clear error when the file is missing).

    threads: intra-op threads (None = onnxruntime's default, one per core). spin: let idle pool
    threads busy-wait between calls; off by default because a detector runs once every few
    frames beside the SLAM loop, whose threads the spinning would starve (worst when the detector
    runs asynchronously).
    """
    import onnxruntime as ort

    model_path = Path(model_path)
    if not model_path.is_file():
        raise FileNotFoundError(f"ONNX model file not found: {model_path}")
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = int(threads)
    if not spin:
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return ort.InferenceSession(str(model_path), sess_options=options, providers=execution_providers(device))

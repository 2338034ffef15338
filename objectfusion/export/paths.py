"""Which files an export writes, decided before anything is computed or written.

``--out PATH`` names what is written:

- a file ending in ``.<fmt>``: that file only. Side files only when asked: ``with_points`` (the
  labelled surfel point cloud) and ``with_objects`` (objects.json); ``True`` puts them beside the
  scene file as ``<stem>_surfels.ply`` / ``<stem>_objects.json``, a path puts them there.
- a folder (an existing folder, or a path without a suffix): the documented set
  :data:`FOLDER_SET` inside it: ``scene.<fmt>``, ``objects.json``, ``surfels.ply``, and for the
  single-mesh formats (ply, obj) ``objects/<class>_<id>.<fmt>``, one mesh per object.

An existing file is never replaced unless ``force``: :func:`refuse_existing` raises
:class:`ExportExistsError` naming it, before the first byte is written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional, Union

FOLDER_SET = ("scene.<fmt>", "objects.json", "surfels.ply", "objects/<class>_<id>.<fmt> (ply, obj)")
# Formats whose scene file holds the objects as separate nodes / prims (no per-object files needed).
SCENE_GRAPH_FORMATS = ("glb", "usd", "usda", "usdz")

SideFile = Union[None, bool, str, Path]


class ExportError(ValueError):
    """An export request that cannot be carried out (bad path, format or option); the message says why."""


class ExportExistsError(ExportError, FileExistsError):
    """A file the export would write already exists and ``force`` was not given."""


@dataclass
class ExportPaths:
    """The files of one export. ``object_dir`` is set when one mesh file per object is written."""

    fmt: str
    scene: Path
    points: Optional[Path] = None
    objects_json: Optional[Path] = None
    object_dir: Optional[Path] = None
    folder_mode: bool = False
    extra: list[Path] = field(default_factory=list)

    def object_file(self, name: str) -> Path:
        assert self.object_dir is not None
        return self.object_dir / f"{name}.{self.fmt}"

    def fixed(self) -> list[Path]:
        """The files known before the map is read (per-object files come later)."""
        return [p for p in (self.scene, self.points, self.objects_json) if p is not None]


def _side(value: SideFile, default: Path, what: str) -> Optional[Path]:
    if value is None or value is False:
        return None
    if value is True:
        return default
    p = Path(value)
    if p.is_dir():
        raise ExportError(f"export: the {what} path {p} is a folder; give a file name")
    return p


def plan_paths(fmt: str, out_path: str | Path, formats: Iterable[str], with_points: SideFile = None,
               with_objects: SideFile = None) -> ExportPaths:
    """The files of an export of format ``fmt`` to ``out_path`` (see the module docstring)."""
    formats = tuple(formats)
    if fmt not in formats:
        raise ExportError(f"export format must be one of {', '.join(formats)}, got {fmt!r}")
    out = Path(out_path)
    if out.suffix.lower() == f".{fmt}" and not out.is_dir():
        paths = ExportPaths(fmt, out,
                            points=_side(with_points, out.with_name(f"{out.stem}_surfels.ply"), "point cloud"),
                            objects_json=_side(with_objects, out.with_name(f"{out.stem}_objects.json"), "objects"))
    elif out.is_dir() or not out.suffix:
        paths = ExportPaths(fmt, out / f"scene.{fmt}", folder_mode=True,
                            points=_side(True if with_points is None else with_points, out / "surfels.ply", "point cloud"),
                            objects_json=_side(True if with_objects is None else with_objects, out / "objects.json",
                                               "objects"),
                            object_dir=None if fmt in SCENE_GRAPH_FORMATS else out / "objects")
    else:
        raise ExportError(f"export --out {out}: expected a folder or a file ending in .{fmt}")
    named = [p.resolve() for p in paths.fixed()]
    if len(set(named)) != len(named):
        raise ExportError(f"export: two outputs would be the same file: {', '.join(map(str, paths.fixed()))}")
    return paths


def refuse_existing(paths: Iterable[Path], force: bool) -> None:
    """Raise :class:`ExportExistsError` naming the first of ``paths`` that exists (unless ``force``)."""
    if force:
        return
    for p in paths:
        if p.exists():
            raise ExportExistsError(f"export: {p} already exists; not replacing it (use --force to overwrite)")

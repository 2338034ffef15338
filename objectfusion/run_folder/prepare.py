"""Before a run writes anything: is the output folder free for it, writable, with room on its disk?

- A folder that already holds a run (any of ``RUN_MARKERS``) is refused, naming the folder,
  unless the run resumes it or overwrites it.
- Overwriting removes only the files a run writes (``RUN_FILES``, the frame images under
  ``segmentation/`` and ``thumbnails/``, ``checkpoints/``); anything else in the folder is left alone.
- The folder must be creatable and writable, and its disk must have ``min_free_mb`` free.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

from objectfusion.run_folder.layout import (
    CHECKPOINT_DIR, RUN_FILES, RUN_MARKERS, SEGMENTATION_DIR, THUMBNAILS_DIR,
)
from objectfusion.run_folder.read import RunFolderError

_FRAME_IMAGE = re.compile(r"^\d{6}(_color)?\.(png|jpg)$")
_FRAME_IMAGE_TEMP = re.compile(r"^\.\d{6}(_color)?\..+\.png$")


def _is_run_temporary(name: str) -> bool:
    """A temporary of the atomic writers (``.trajectory.txt.XXXX.tmp``, ``map.surfels.XXXX.tmp``)."""
    return name.endswith(".tmp") and any(name.lstrip(".").startswith(f + ".") for f in RUN_FILES)


def holds_run(folder: Path) -> bool:
    """Whether ``folder`` holds (part of) a run: any of the run-folder marker files."""
    folder = Path(folder)
    return folder.is_dir() and any((folder / m).exists() for m in RUN_MARKERS)


def check_writable(folder: Path, min_free_mb: int) -> None:
    """Create ``folder`` if needed and check a file can be created in it and its disk has room."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"output folder {folder}: cannot be created ({exc.strerror or exc})") from None
    if not folder.is_dir():
        raise RunFolderError(f"output folder {folder}: exists and is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-check-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise RunFolderError(f"output folder {folder}: not writable ({exc.strerror or exc})") from None
    if min_free_mb > 0:
        free_mb = shutil.disk_usage(folder).free / 2**20
        if free_mb < min_free_mb:
            raise RunFolderError(
                f"output folder {folder}: only {free_mb:.0f} MiB free on its disk, the run needs at least "
                f"{min_free_mb} MiB (output.min_free_mb)")


def remove_run_files(folder: Path) -> list[Path]:
    """Delete what a run wrote in ``folder`` (and nothing else); returns the removed paths."""
    folder = Path(folder)
    removed: list[Path] = []
    for name in RUN_FILES:
        p = folder / name
        if p.is_file() or p.is_symlink():
            p.unlink()
            removed.append(p)
    for p in folder.iterdir():
        # temporaries of the atomic writers, left by a killed run
        if p.is_file() and _is_run_temporary(p.name):
            p.unlink()
            removed.append(p)
    ckpt = folder / CHECKPOINT_DIR
    if ckpt.is_dir() and not ckpt.is_symlink():
        shutil.rmtree(ckpt)
        removed.append(ckpt)
    for sub in (folder / SEGMENTATION_DIR, folder / THUMBNAILS_DIR):
        if sub.is_dir() and not sub.is_symlink():
            removed += _remove_frame_images(sub)
    return removed


def _remove_frame_images(root: Path) -> list[Path]:
    removed = []
    for dirpath, dirnames, filenames in os.walk(root, topdown=False):
        d = Path(dirpath)
        for f in filenames:
            if _FRAME_IMAGE.match(f) or _FRAME_IMAGE_TEMP.match(f):
                (d / f).unlink()
                removed.append(d / f)
        try:
            d.rmdir()  # only when now empty: the user's own files keep their folder
        except OSError:
            pass
    return removed


def prepare_out_dir(folder: Path, *, resume: bool, overwrite: bool, min_free_mb: int) -> None:
    """Check ``folder`` before a run: refuse a folder holding a run unless resume/overwrite,
    clear the old run's files on overwrite, and check it is writable with room on its disk."""
    folder = Path(folder)
    if resume and overwrite:
        raise RunFolderError("--resume and --overwrite exclude each other: continue the run in the folder, or replace it")
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"output folder {folder}: exists and is not a folder")
    if holds_run(folder) and not resume:
        if not overwrite:
            raise RunFolderError(
                f"output folder {folder} already holds a run; pass --resume to continue it or --overwrite to "
                "replace it (or choose another --out)")
        remove_run_files(folder)
    check_writable(folder, min_free_mb)

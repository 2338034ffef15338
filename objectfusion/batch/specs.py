"""Batch SPEC arguments to recordings, each with a stable run-folder name.

A SPEC is a dataset folder, a ROS bag, ``synthetic:NAME``, or a text file listing such specs one
per line (blank lines and ``#`` comments skipped; relative paths are relative to the list file).
A recording's folder name is its file or folder name made filesystem-safe (``fr1_xyz``,
``office.bag`` -> ``office``, ``synthetic:multi`` -> ``synthetic-multi``). Two recordings with
the same name (``a/seq`` and ``b/seq``) each get a suffix from a hash of their resolved path, so
re-running the same command maps every recording to the same folder.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

from objectfusion.datasets.errors import DatasetError

SYNTHETIC_PREFIX = "synthetic:"
REALSENSE_PREFIX = "realsense:"
LIST_SUFFIXES = (".txt", ".list")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass(frozen=True)
class Recording:
    """One recording of a batch: its dataset spec (as ``objectfusion run`` takes it) and folder name."""

    spec: str
    name: str


def _is_list_file(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in LIST_SUFFIXES


def _read_list(path: Path, seen: tuple[Path, ...]) -> list[str]:
    if path.resolve() in seen:
        raise DatasetError(f"{path}: the list includes itself")
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith((SYNTHETIC_PREFIX, REALSENSE_PREFIX)):
            out.append(line)
            continue
        entry = Path(line).expanduser()
        entry = entry if entry.is_absolute() else path.parent / entry
        if not entry.exists():
            raise DatasetError(f"{path}:{lineno}: {line!r} not found (expected a dataset folder, a bag, "
                               "synthetic:NAME or another list file)")
        out.extend(_read_list(entry, seen + (path.resolve(),)) if _is_list_file(entry) else [str(entry)])
    return out


def expand_specs(specs: list[str]) -> list[str]:
    """The dataset specs named by the arguments, list files expanded, in order, duplicates dropped."""
    out: list[str] = []
    for spec in specs:
        if spec.startswith((SYNTHETIC_PREFIX, REALSENSE_PREFIX)):
            out.append(spec)
            continue
        path = Path(spec).expanduser()
        if not path.exists():
            raise DatasetError(f"{spec}: not found (expected a dataset folder, a bag, synthetic:NAME or a list file)")
        out.extend(_read_list(path, ()) if _is_list_file(path) else [str(path)])
    unique, keys = [], set()
    for s in out:
        key = s if s.startswith((SYNTHETIC_PREFIX, REALSENSE_PREFIX)) else str(Path(s).resolve())
        if key not in keys:
            keys.add(key)
            unique.append(s)
    return unique


def base_name(spec: str) -> str:
    """Filesystem-safe folder name of a spec before collisions are resolved."""
    if spec.startswith((SYNTHETIC_PREFIX, REALSENSE_PREFIX)):
        prefix, _, rest = spec.partition(":")
        raw = f"{prefix}-{rest}" if rest else prefix
    else:
        p = Path(spec)
        raw = p.stem if p.is_file() else p.resolve().name
    return _UNSAFE.sub("_", raw).strip("._") or "recording"


def _digest(spec: str) -> str:
    key = spec if spec.startswith((SYNTHETIC_PREFIX, REALSENSE_PREFIX)) else str(Path(spec).resolve())
    return hashlib.sha1(key.encode()).hexdigest()[:6]


def recordings(specs: list[str]) -> list[Recording]:
    """Expand the arguments and name each recording's run folder."""
    expanded = expand_specs(specs)
    names = [base_name(s) for s in expanded]
    counts = {n: names.count(n) for n in names}
    return [Recording(s, n if counts[n] == 1 else f"{n}-{_digest(s)}") for s, n in zip(expanded, names)]

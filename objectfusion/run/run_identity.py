"""What makes two runs the same run, so a resume can refuse another dataset or configuration.

The identity is the dataset (spec, layout, selected frame count and a hash of their timestamps)
and the full configuration, except the keys that only change how the run looks, not what it
computes (``IGNORED_KEYS``).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from objectfusion.config import RunConfig, yaml_io
from objectfusion.datasets import Dataset

IGNORED_KEYS = ("output.progress",)
"""Dotted config keys a resume may change (presentation only)."""


def dataset_spec_key(spec: str | Path) -> str:
    """A dataset spec in a form that does not depend on the working directory."""
    s = str(spec)
    if s.startswith("synthetic:"):
        return s
    return os.path.realpath(s)


def run_identity(dataset_spec: str | Path, dataset: Dataset, config: RunConfig) -> dict:
    stamps = dataset.timestamps.tobytes()
    flat = _flatten(yaml_io.to_dict(config))
    for k in IGNORED_KEYS:
        flat.pop(k, None)
    return {
        "dataset": {"spec": dataset_spec_key(dataset_spec), "layout": dataset.layout, "frames": len(dataset),
                    "timestamps_sha256": hashlib.sha256(stamps).hexdigest()},
        # through JSON, as the checkpoint manifest stores it (tuples become lists)
        "config": json.loads(json.dumps(flat)),
    }


def identity_differences(saved: dict, current: dict) -> list[str]:
    """Human-readable differences between two identities ([] when they are the same run)."""
    out = []
    sd, cd = saved.get("dataset", {}), current.get("dataset", {})
    for k in ("spec", "layout", "frames", "timestamps_sha256"):
        if sd.get(k) != cd.get(k):
            label = "frame timestamps" if k == "timestamps_sha256" else k
            if k == "timestamps_sha256":
                out.append("dataset frame timestamps differ")
            else:
                out.append(f"dataset {label}: checkpoint has {sd.get(k)!r}, now {cd.get(k)!r}")
    sc, cc = saved.get("config", {}), current.get("config", {})
    for k in sorted(set(sc) | set(cc)):
        if k in IGNORED_KEYS:
            continue
        if sc.get(k, "<unset>") != cc.get(k, "<unset>"):
            out.append(f"config {k}: checkpoint has {sc.get(k, '<unset>')!r}, now {cc.get(k, '<unset>')!r}")
    return out


def _flatten(d, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = list(v) if isinstance(v, tuple) else v
    return out

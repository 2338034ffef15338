"""Typed configuration: YAML + dotted overrides, with errors that name the key and the type."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import pytest
import yaml

from objectfusion.config import yaml_io
from objectfusion.config import RunConfig, load_run_config
from objectfusion.config.default_yaml import default_yaml, undocumented_fields
from objectfusion.config.yaml_io import ConfigError

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Inner:
    weight: float = 1.0
    mode: Literal["a", "b"] = "a"
    names: list[str] = field(default_factory=list)


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    count: int = 3
    path: Optional[str] = None
    flag: bool = False


def test_override_sets_nested_value_and_keeps_other_defaults():
    cfg = yaml_io.load(Outer, overrides=["inner.weight=10", "path=/x"])
    assert cfg.inner.weight == 10.0 and isinstance(cfg.inner.weight, float)
    assert cfg.inner.mode == "a" and cfg.count == 3 and cfg.path == "/x"


def test_yaml_file_then_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("inner:\n  mode: b\n  names: [chair, tv]\ncount: 5\n")
    cfg = yaml_io.load(Outer, [f], ["count=7"])
    assert cfg.inner.mode == "b" and cfg.inner.names == ["chair", "tv"] and cfg.count == 7


@pytest.mark.parametrize(
    "override, message",
    [
        ("inner.weigth=2", "unknown key inner.weigth: known keys under inner are mode, names, weight"),
        ("inner.weight=ten", "inner.weight: expected float, got str 'ten'"),
        ("count=1.5", "count: expected int, got float 1.5"),
        ("flag=1", r"flag: expected bool \(true/false\), got int 1"),
        ("inner.mode=c", "inner.mode: expected one of 'a', 'b', got 'c'"),
        ("inner=3", r"inner: expected a mapping of Inner fields, got int 3"),
        ("nokey", "expected KEY=VALUE"),
    ],
)
def test_bad_overrides_name_key_and_expected_type(override, message):
    with pytest.raises(ConfigError, match=message):
        yaml_io.load(Outer, overrides=[override])


def test_yaml_errors_name_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("count: 2\ninner: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:\d+: invalid YAML"):
        yaml_io.load(Outer, [f])
    g = tmp_path / "typo.yaml"
    g.write_text("cuont: 2\n")
    with pytest.raises(ConfigError, match=r"typo.yaml: unknown key cuont"):
        yaml_io.load(Outer, [g])


def test_dump_round_trip():
    cfg = yaml_io.load(Outer, overrides=["inner.names=[a, b]", "flag=true"])
    again = yaml_io.load(Outer, overrides=[])
    again = yaml_io.merge(again, yaml.safe_load(yaml_io.dump_yaml(cfg)))
    assert again == cfg


def test_run_config_rejects_unknown_section():
    with pytest.raises(ConfigError, match="unknown key trackng"):
        load_run_config(overrides=["trackng.icp_weight=10"])


def test_every_parameter_is_documented_and_default_yaml_is_current():
    assert undocumented_fields(RunConfig) == []
    assert (REPO / "configs" / "default.yaml").read_text() == default_yaml(RunConfig()), (
        "configs/default.yaml is stale: run `python -m objectfusion.config.default_yaml > configs/default.yaml`"
    )


@pytest.mark.parametrize("preset", sorted(p.name for p in (REPO / "configs").glob("*.yaml")))
def test_every_shipped_preset_loads(preset):
    load_run_config([REPO / "configs" / preset])


@pytest.mark.parametrize("text", [".nan", ".inf", "-.inf", "1.0e+999"])
def test_non_finite_floats_are_refused_naming_the_key(tmp_path, text):
    from objectfusion.config import ConfigError, load_run_config

    p = tmp_path / "c.yaml"
    p.write_text(f"slam:\n  tracking:\n    icp_weight: {text}\n")
    with pytest.raises(ConfigError, match=r"slam\.tracking\.icp_weight: expected a finite float"):
        load_run_config([p])

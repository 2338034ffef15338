"""Per-class numbers given in config as ``["class=value", ...]`` (score thresholds, sizes)."""

from __future__ import annotations

from typing import Callable, Iterable

from detection.vocabulary import COCO80


def parse_class_values(entries: Iterable[str], field: str, token: str, noun: str,
                       valid: Callable[[float], bool], expected: str) -> dict[str, float]:
    """{"mouse": 0.25, ...} from ["mouse=0.25", ...]. A malformed entry, an unknown COCO-80 class,
    a non-number or a value failing ``valid`` is a ValueError naming the config ``field``;
    ``token`` / ``noun`` name the value in those messages ("class=score", "score of 'cup'") and
    ``expected`` says what ``valid`` accepts ("in [0, 1]")."""
    out: dict[str, float] = {}
    for e in entries:
        name, sep, value = str(e).rpartition("=")
        if not sep or not name:
            raise ValueError(f"{field}: expected 'class={token}', got {e!r}")
        if name not in COCO80:
            raise ValueError(f"{field}: {name!r} is not a COCO-80 class name")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"{field}: {noun} of {name!r} is not a number: {value!r}") from None
        if not valid(v):
            raise ValueError(f"{field}: {noun} of {name!r} must be {expected}, got {v}")
        out[name] = v
    return out

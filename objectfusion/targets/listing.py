"""How many labelled surfels a target needs to be listed in objects.json.

One fixed count hides small objects: the map fuses at the pipeline's fusion resolution, where a
mouse seen as an 11 x 22 pixel box at full resolution covers ~60 map pixels, so even a perfectly
labelled mouse carries a few dozen surfels, and its labelled part far fewer. The count a target
needs therefore scales with the area its box covers at the fusion resolution (at most one surfel
per map pixel is fused per view), capped by the fixed count for large boxes and floored so that a
labelling accident of one or two surfels is still no object.

A target is also listed only when it was confirmed consistently: its seen rate (the share of the
views in which the map's render shows it where a CNN box confirmed it) must reach
``targets.list_min_seen_rate``. A duplicate (a piece of an object labelled by a second, shifted
box) or a false object is confirmed in a minority of the views that show it, a real object in most.
"""

from __future__ import annotations

import math


def min_listed_surfels(box_width_px: float, box_height_px: float, map_scale: float,
                       min_surfels: int, min_fill: float, floor: int) -> int:
    """Surfels a target needs to be listed: ``min_fill`` times its box's area in map pixels
    (box width / height in pixels of the input frame, ``map_scale`` = fusion width / input width),
    clipped to [``floor``, ``min_surfels``]. ``min_fill`` <= 0 gives ``min_surfels`` (one count
    for every box)."""
    if min_fill <= 0:
        return int(min_surfels)
    area = max(float(box_width_px), 0.0) * max(float(box_height_px), 0.0) * float(map_scale) ** 2
    need = math.ceil(min_fill * area) if math.isfinite(area) else int(min_surfels)
    return int(min(max(need, int(floor)), int(min_surfels)))


def is_listed(n_surfels: int, need_surfels: int, seen_rate: float, min_seen_rate: float) -> bool:
    """Whether a target with ``n_surfels`` labelled surfels (``need_surfels`` needed, see
    :func:`min_listed_surfels`) and seen rate ``seen_rate`` (0..1) is an object of objects.json:
    enough surfels and seen in at least ``min_seen_rate`` of the views that should show it."""
    return int(n_surfels) >= int(need_surfels) and float(seen_rate) >= float(min_seen_rate)

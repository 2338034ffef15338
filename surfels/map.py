"""The surfel map: a struct of arrays of torch tensors, one row per surfel.

Core fields (world frame, metres, OpenCV axes):

======== ======= ========= ==========================================================
name     shape   dtype     meaning
======== ======= ========= ==========================================================
position (N, 3)  float32   surfel centre, world frame, metres
normal   (N, 3)  float32   unit normal, world frame
color    (N, 3)  float32   RGB in [0, 1]
radius   (N,)    float32   disc radius, metres
confidence (N,)  float32   accumulated observation weight (EF: stable at >= 10)
t0       (N,)    int32     frame index at which the surfel was created
t        (N,)    int32     frame index of the last update (association)
======== ======= ========= ==========================================================

That is 52 bytes per surfel before extra channels.

Extra per-surfel channels
-------------------------
Other layers (e.g. the semantic labeller) attach their own per-surfel attributes with
``add_channel(name, width, dtype, fill)``: e.g. ``"label_prob"`` (N, K+1) float16 or ``"instance"``
(N, 1) int32. Channels live in the same struct of arrays as the core fields, so every operation
that adds, removes or reorders surfels (``append``, ``keep``, ``remove``) does the same to every
channel: row ``i`` of a channel always belongs to surfel ``i``. New surfels get the channel's fill
value. Channels are saved and loaded with the map (``surfels.map_io``).

Row indices (e.g. a render's index map) stay valid until the next ``keep`` / ``remove``; those
return the old -> new row mapping and bump ``generation`` so holders of indices can tell.

Capacity grows geometrically (``growth_factor``), so appending a frame's new surfels does not
reallocate every frame. All accessors return views of the live rows ``[0, len(map))``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

CORE_FIELDS: dict[str, tuple[int | None, torch.dtype]] = {
    "position": (3, torch.float32),
    "normal": (3, torch.float32),
    "color": (3, torch.float32),
    "radius": (None, torch.float32),
    "confidence": (None, torch.float32),
    "t0": (None, torch.int32),
    "t": (None, torch.int32),
}
"""Core field name -> (width or None for a 1-D field, dtype)."""


@dataclass(frozen=True)
class ChannelSpec:
    """An extra per-surfel channel: width (None = 1-D (N,) tensor), dtype and fill value of new rows."""

    width: int | None
    dtype: torch.dtype
    fill: float | int | bool


def _resolve_device(device: str | torch.device) -> torch.device:
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"SurfelMap: device {device!r} requested but CUDA is not available")
    return dev


class SurfelMap:
    """A growable struct-of-arrays surfel map (see the module docstring for the fields)."""

    def __init__(self, capacity: int = 65536, device: str | torch.device = "cpu", growth_factor: float = 1.5) -> None:
        if capacity < 1:
            raise ValueError(f"SurfelMap: capacity must be >= 1, got {capacity}")
        if growth_factor <= 1.0:
            raise ValueError(f"SurfelMap: growth_factor must be > 1, got {growth_factor}")
        self.device = _resolve_device(device)
        self.growth_factor = float(growth_factor)
        self._size = 0
        self._capacity = int(capacity)
        self.generation = 0
        """Incremented by every operation that moves rows (keep / remove): row indices held
        elsewhere are stale when the generation has changed."""
        self._specs: dict[str, ChannelSpec] = {}
        self._data: dict[str, torch.Tensor] = {}
        for name, (width, dtype) in CORE_FIELDS.items():
            self._register(name, ChannelSpec(width, dtype, 0))

    # ----------------------------------------------------------------------------- storage

    def _register(self, name: str, spec: ChannelSpec) -> None:
        shape = (self._capacity,) if spec.width is None else (self._capacity, spec.width)
        self._specs[name] = spec
        self._data[name] = torch.full(shape, spec.fill, dtype=spec.dtype, device=self.device)

    def __len__(self) -> int:
        return self._size

    @property
    def capacity(self) -> int:
        """Rows allocated (>= len(self))."""
        return self._capacity

    def reserve(self, capacity: int) -> None:
        """Make room for at least ``capacity`` surfels, growing geometrically."""
        if capacity <= self._capacity:
            return
        new_cap = max(int(capacity), int(self._capacity * self.growth_factor) + 1)
        for name, spec in self._specs.items():
            old = self._data[name]
            shape = (new_cap,) if spec.width is None else (new_cap, spec.width)
            buf = torch.full(shape, spec.fill, dtype=spec.dtype, device=self.device)
            buf[: self._size] = old[: self._size]
            self._data[name] = buf
        self._capacity = new_cap

    # ----------------------------------------------------------------------------- fields

    @property
    def position(self) -> torch.Tensor:
        """(N, 3) float32 world-frame centres, metres (live view)."""
        return self._data["position"][: self._size]

    @property
    def normal(self) -> torch.Tensor:
        """(N, 3) float32 world-frame unit normals (live view)."""
        return self._data["normal"][: self._size]

    @property
    def color(self) -> torch.Tensor:
        """(N, 3) float32 RGB in [0, 1] (live view)."""
        return self._data["color"][: self._size]

    @property
    def radius(self) -> torch.Tensor:
        """(N,) float32 disc radii, metres (live view)."""
        return self._data["radius"][: self._size]

    @property
    def confidence(self) -> torch.Tensor:
        """(N,) float32 accumulated confidence (live view)."""
        return self._data["confidence"][: self._size]

    @property
    def t0(self) -> torch.Tensor:
        """(N,) int32 creation frame index (live view)."""
        return self._data["t0"][: self._size]

    @property
    def t(self) -> torch.Tensor:
        """(N,) int32 last-update frame index (live view)."""
        return self._data["t"][: self._size]

    def field(self, name: str) -> torch.Tensor:
        """Live view of a core field or extra channel by name."""
        if name not in self._data:
            raise KeyError(f"SurfelMap: no field or channel named {name!r}; have {sorted(self._data)}")
        return self._data[name][: self._size]

    # ----------------------------------------------------------------------------- channels

    def add_channel(self, name: str, width: int | None, dtype: torch.dtype, fill: float | int | bool = 0) -> torch.Tensor:
        """Register an extra per-surfel channel and return its live view.

        width: columns per surfel (the view is (N, width)); None makes a 1-D (N,) channel.
        dtype: torch dtype of the channel. fill: value given to existing and new surfels.
        Registering an existing channel with the same spec is a no-op; with another spec, an error.
        """
        if name in CORE_FIELDS:
            raise ValueError(f"SurfelMap.add_channel: {name!r} is a core field")
        if width is not None and int(width) < 1:
            raise ValueError(f"SurfelMap.add_channel({name!r}): width must be >= 1 or None, got {width}")
        spec = ChannelSpec(None if width is None else int(width), dtype, fill)
        if name in self._specs:
            if self._specs[name] != spec:
                raise ValueError(f"SurfelMap.add_channel: channel {name!r} exists as {self._specs[name]}, asked {spec}")
            return self.channel(name)
        self._register(name, spec)
        return self.channel(name)

    def channel(self, name: str) -> torch.Tensor:
        """Live (N, width) view (or (N,) for width None) of an extra channel."""
        if name not in self._specs or name in CORE_FIELDS:
            raise KeyError(f"SurfelMap: no channel named {name!r}; channels are {self.channel_names}")
        return self._data[name][: self._size]

    def has_channel(self, name: str) -> bool:
        return name in self._specs and name not in CORE_FIELDS

    @property
    def channel_names(self) -> list[str]:
        """Names of the extra channels, in registration order."""
        return [n for n in self._specs if n not in CORE_FIELDS]

    def channel_spec(self, name: str) -> ChannelSpec:
        return self._specs[name]

    # ----------------------------------------------------------------------------- edits

    def append(
        self,
        position: torch.Tensor,
        normal: torch.Tensor,
        color: torch.Tensor,
        radius: torch.Tensor,
        confidence: torch.Tensor,
        t0: int | torch.Tensor,
        t: int | torch.Tensor | None = None,
        **channels: torch.Tensor,
    ) -> torch.Tensor:
        """Append M surfels; returns their row indices (M,) int64.

        Tensors are moved to the map's device and cast to each field's dtype. t0 / t may be a scalar
        frame index. Channels not given get their fill value; given ones must be registered.
        """
        m = int(position.shape[0])
        if position.ndim != 2 or position.shape[1] != 3:
            raise ValueError(f"SurfelMap.append: position must be (M, 3), got {tuple(position.shape)}")
        start = self._size
        self.reserve(start + m)
        values = {
            "position": position,
            "normal": normal,
            "color": color,
            "radius": radius,
            "confidence": confidence,
            "t0": t0,
            "t": t0 if t is None else t,
        }
        for name, value in channels.items():
            if not self.has_channel(name):
                raise KeyError(f"SurfelMap.append: unknown channel {name!r}; channels are {self.channel_names}")
            values[name] = value
        for name, value in values.items():
            dst = self._data[name][start : start + m]
            if isinstance(value, torch.Tensor):
                if value.shape[0] != m:
                    raise ValueError(f"SurfelMap.append: {name} has {value.shape[0]} rows, position has {m}")
                dst.copy_(value.reshape(dst.shape))
            else:
                dst.fill_(value)
        # Channels not given: rows past the old size may hold data of removed surfels; reset them.
        for name, spec in self._specs.items():
            if name not in values:
                self._data[name][start : start + m] = spec.fill
        self._size = start + m
        return torch.arange(start, start + m, device=self.device)

    def keep(self, mask: torch.Tensor) -> torch.Tensor:
        """Keep only surfels where ``mask`` (N,) bool is True, compacting every field and channel.

        Order is preserved. Returns the old -> new row map (N,) int64, -1 for removed rows.
        """
        if mask.shape != (self._size,) or mask.dtype != torch.bool:
            raise ValueError(f"SurfelMap.keep: mask must be ({self._size},) bool, got {tuple(mask.shape)} {mask.dtype}")
        mask = mask.to(self.device)
        remap = torch.full((self._size,), -1, dtype=torch.int64, device=self.device)
        kept = torch.nonzero(mask).squeeze(1)
        n = int(kept.shape[0])
        remap[kept] = torch.arange(n, device=self.device)
        if n < self._size:
            # Rows before the first removed one stay where they are: move only the tail, with
            # index_select (several times faster than advanced indexing on CPU).
            first = int(torch.nonzero(~mask[: self._size])[0, 0])
            tail = kept[first:]
            for name in self._data:
                buf = self._data[name]
                buf[first:n] = buf.index_select(0, tail)
            self._size = n
            self.generation += 1
        return remap

    def remove(self, mask: torch.Tensor) -> torch.Tensor:
        """Remove surfels where ``mask`` (N,) bool is True; see :meth:`keep`."""
        return self.keep(~mask)

    def clear(self) -> None:
        """Remove every surfel (capacity and channels are kept)."""
        self._size = 0
        self.generation += 1

    # ----------------------------------------------------------------------------- queries

    def active_mask(self, frame: int, window: int) -> torch.Tensor:
        """(N,) bool: surfels updated within the last ``window`` frames before ``frame`` (EF's active area)."""
        return self.t >= (int(frame) - int(window))

    def stable_mask(self, threshold: float) -> torch.Tensor:
        """(N,) bool: surfels whose confidence reached ``threshold``."""
        return self.confidence >= threshold

    def to(self, device: str | torch.device) -> "SurfelMap":
        """Move all storage to ``device`` (in place); returns self."""
        dev = _resolve_device(device)
        for name in self._data:
            self._data[name] = self._data[name].to(dev)
        self.device = dev
        return self

    def nbytes_per_surfel(self) -> int:
        """Bytes of one surfel row over all fields and channels."""
        total = 0
        for spec in self._specs.values():
            elem = torch.empty((), dtype=spec.dtype).element_size()
            total += elem * (1 if spec.width is None else spec.width)
        return total

    def __repr__(self) -> str:
        return f"SurfelMap({self._size} surfels, capacity {self._capacity}, channels {self.channel_names}, device {self.device})"

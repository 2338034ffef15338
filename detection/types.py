"""The 2D detection record every detector returns."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Detection:
    """One axis-aligned 2D box in image pixels (the paper's eq. 2-6 convention).

    x_left, y_top: top-left corner in pixels (column, row); width, height: box size in pixels.
    class_name / class_id: the project's vocabulary (COCO-80 names, ids 0..79 in coco80 order).
    score: confidence in [0, 1].
    frame_index: index of the frame the detector saw (set by the scheduler; -1 when unknown).
    """

    x_left: float
    y_top: float
    width: float
    height: float
    class_name: str
    class_id: int
    score: float
    frame_index: int = -1
    extras: dict = field(default_factory=dict, compare=False, hash=False)

    @property
    def x_right(self) -> float:
        return self.x_left + self.width

    @property
    def y_bottom(self) -> float:
        return self.y_top + self.height

    @property
    def xyxy(self) -> tuple[float, float, float, float]:
        """(x_left, y_top, x_right, y_bottom) in pixels."""
        return (self.x_left, self.y_top, self.x_left + self.width, self.y_top + self.height)

    @classmethod
    def from_xyxy(cls, x0: float, y0: float, x1: float, y1: float, class_name: str, class_id: int, score: float, **kw) -> "Detection":
        return cls(float(x0), float(y0), float(x1 - x0), float(y1 - y0), class_name, int(class_id), float(score), **kw)

    def to_dict(self) -> dict:
        return {
            "x_left": self.x_left, "y_top": self.y_top, "width": self.width, "height": self.height,
            "class_name": self.class_name, "class_id": self.class_id, "score": self.score,
        }

"""The project's class vocabulary: the 80 COCO detection classes.

``class_id`` is the 0-based position in this list (the order of NanoDet's COCO-80 head, file
``coco80.txt`` shipped with the model). Class masks written by the synthetic generator store
``class_id + 1`` so that 0 can mean background.
"""

from __future__ import annotations

COCO80: tuple[str, ...] = (
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
)

_ID_BY_NAME = {name: i for i, name in enumerate(COCO80)}


def class_id(name: str) -> int:
    """COCO-80 id of a class name; raises KeyError listing nothing but the bad name."""
    try:
        return _ID_BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown class name {name!r}: not one of the 80 COCO classes") from None


def class_name(class_id_: int) -> str:
    """COCO-80 name of a 0-based class id."""
    if not 0 <= class_id_ < len(COCO80):
        raise KeyError(f"class id {class_id_} out of range 0..{len(COCO80) - 1}")
    return COCO80[class_id_]

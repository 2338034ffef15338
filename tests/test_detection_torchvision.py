"""torchvision Faster R-CNN (optional): COCO-91 -> COCO-80 mapping, and well-formed output."""

from __future__ import annotations

import numpy as np
import pytest

from detection.torchvision_frcnn import COCO91_IDS, COCO91_TO_COCO80
from detection.vocabulary import COCO80


def test_coco91_ids_known_categories():
    """Original COCO category ids (instances_*.json): person 1, bottle 44, cup 47, dining table 67,
    tv 72, keyboard 76, book 84, toothbrush 90; 12, 26, 29, 30, 45, 66, 68, 69, 71, 83 unused."""
    known = {"person": 1, "bottle": 44, "cup": 47, "dining table": 67, "tv": 72, "keyboard": 76,
             "book": 84, "toothbrush": 90}
    for name, cid in known.items():
        assert COCO91_IDS[COCO80.index(name)] == cid
        assert COCO80[COCO91_TO_COCO80[cid]] == name
    assert all(COCO91_TO_COCO80[i] == -1 for i in (0, 12, 26, 29, 30, 45, 66, 68, 69, 71, 83))
    assert sorted(COCO91_IDS) == list(COCO91_IDS) and len(set(COCO91_IDS)) == 80


def test_random_weights_give_well_formed_detections(tmp_path):
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchvision")
    import detection

    torch.manual_seed(0)
    det = detection.create("torchvision", weights=None, weights_backbone=None, score_threshold=0.0,
                           architecture="fasterrcnn_mobilenet_v3_large_fpn", device="cpu")
    rgb = (np.random.default_rng(0).random((240, 320, 3)) * 255).astype(np.uint8)
    dets = det.detect(rgb)
    for d in dets:
        assert 0 <= d.x_left <= d.x_right <= 320 and 0 <= d.y_top <= d.y_bottom <= 240
        assert 0.0 <= d.score <= 1.0 and COCO80[d.class_id] == d.class_name
    # A state dict saved offline loads back through weights_path=.
    path = tmp_path / "frcnn.pt"
    torch.save(det.model.state_dict(), path)
    again = detection.create("torchvision", weights_path=str(path), score_threshold=0.0,
                             architecture="fasterrcnn_mobilenet_v3_large_fpn", device="cpu")
    np.testing.assert_allclose([d.xyxy for d in again.detect(rgb)], [d.xyxy for d in dets], atol=1e-3)


def test_missing_torchvision_gives_install_hint():
    try:
        import torchvision  # noqa: F401
    except ImportError:
        import detection

        with pytest.raises(ImportError, match="pip install"):
            detection.create("torchvision")
    else:
        pytest.skip("torchvision is installed")

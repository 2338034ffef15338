"""Label fusion (eq. 16-18) against hand-computed numbers."""

import pytest
import torch

from objectfusion.labelling.config import LabellingConfig
from objectfusion.labelling.label_fusion import (
    BACKGROUND, EMPTY_ID, NUM_LABELS, LabelState, bytes_per_surfel, current_labels, fuse_observations, to_dense,
)


def _obs(state, cfg, label, a, row=0, tid=None):
    rows = torch.tensor([row])
    fuse_observations(state, rows, torch.tensor([label]), torch.tensor([a]), cfg,
                      None if tid is None else torch.tensor([tid]))


def _p(state, row=0):
    return to_dense(state.ids[row:row + 1], state.probs[row:row + 1])[0]


def test_bytes_per_surfel_documented():
    assert bytes_per_surfel(4) == 21
    s = LabelState.empty(10, 4)
    total = sum(t.element_size() * t.numel() for t in (s.ids, s.probs, s.instance, s.lam, s.top, s.top_p))
    assert total == 10 * bytes_per_surfel(4)


def test_first_observation_from_uniform_gives_the_score():
    # Uniform prior 1/81; likelihood 0.8 for class 0 and 0.2/80 for the 80 others:
    # P(0) = 0.8 / (0.8 + 80 * 0.0025) = 0.8. No history label -> lambda stays 1.
    cfg = LabellingConfig()
    s = LabelState.empty(1)
    _obs(s, cfg, 0, 0.8)
    p = _p(s)
    assert p[0].item() == pytest.approx(0.8, abs=1e-3)
    assert p[1].item() == pytest.approx(0.2 / 80, rel=2e-2)
    assert p.sum().item() == pytest.approx(1.0, abs=1e-3)
    assert s.lam[0, 0].item() == 1.0


def test_two_step_mismatch_lambda_new():
    # Step 1 (above) P = (0.8, 0.0025, 0.0025 ...). Step 2: class 1 with score 0.6:
    #   a = 0.6, b = 0.4 / 80 = 0.005
    #   eq. 16: P(0) ~ 0.8 * 0.005 = 0.004, P(1) ~ 0.0025 * 0.6 = 0.0015,
    #           79 others ~ 79 * 0.0025 * 0.005 = 0.0009875
    #   eq. 18: old label 0 != new label 1 -> lambda = 1 * (1 - 0.96) = 0.04
    #   eq. 17 ("new"): P(1) ~ 0.0015 * 0.04 = 0.00006; Z = 0.0050475
    #   -> P(0) = 0.79247, P(1) = 0.011887
    cfg = LabellingConfig(theta_lambda=0.96, lambda_target="new")
    s = LabelState.empty(1)
    _obs(s, cfg, 0, 0.8)
    _obs(s, cfg, 1, 0.6)
    p = _p(s)
    assert s.lam[0, 0].item() == pytest.approx(0.04, rel=1e-3)
    assert p[0].item() == pytest.approx(0.79247, abs=2e-3)
    assert p[1].item() == pytest.approx(0.011887, rel=1e-2)
    assert p.sum().item() == pytest.approx(1.0, abs=2e-3)


def test_two_step_without_lambda_is_plain_bayes():
    # theta = 0: lambda stays 1, eq. 16 alone: P(0) = 0.004 / 0.0064875 = 0.61657, P(1) = 0.23121.
    cfg = LabellingConfig(theta_lambda=0.0)
    s = LabelState.empty(1)
    _obs(s, cfg, 0, 0.8)
    _obs(s, cfg, 1, 0.6)
    p = _p(s)
    assert p[0].item() == pytest.approx(0.61657, abs=2e-3)
    assert p[1].item() == pytest.approx(0.23121, abs=2e-3)


def test_two_step_mismatch_lambda_old():
    # "old": the history label 0 is scaled: P(0) ~ 0.004 * 0.04 = 0.00016;
    # Z = 0.00016 + 0.0015 + 0.0009875 = 0.0026475 -> P(0) = 0.060435, P(1) = 0.56657.
    cfg = LabellingConfig(lambda_target="old")
    s = LabelState.empty(1)
    _obs(s, cfg, 0, 0.8)
    _obs(s, cfg, 1, 0.6)
    p = _p(s)
    assert p[0].item() == pytest.approx(0.060435, rel=1e-2)
    assert p[1].item() == pytest.approx(0.56657, abs=3e-3)


def test_two_step_match_grows_lambda():
    # Step 2 class 0 again with score 0.6: eq. 16 P(0) ~ 0.8 * 0.6 = 0.48, 80 others ~ 0.2 * 0.005
    # = 0.001; eq. 18 match: lambda = 1.96; eq. 17: 0.48 * 1.96 = 0.9408 -> P(0) = 0.9408 / 0.9418.
    # A third match: lambda = 1.96^2 = 3.8416.
    cfg = LabellingConfig()
    s = LabelState.empty(1)
    _obs(s, cfg, 0, 0.8)
    _obs(s, cfg, 0, 0.6)
    assert s.lam[0, 0].item() == pytest.approx(1.96, rel=1e-3)
    p = _p(s)
    assert p[0].item() == pytest.approx(0.9408 / 0.9418, abs=1e-3)
    assert 1.0 - p[0].item() == pytest.approx(0.001 / 0.9418, rel=0.1)
    _obs(s, cfg, 0, 0.6)
    assert s.lam[0, 0].item() == pytest.approx(1.96 ** 2, rel=2e-3)


def test_lambda_is_clamped():
    cfg = LabellingConfig(lambda_min=0.1, lambda_max=3.0)
    s = LabelState.empty(1)
    for _ in range(6):
        _obs(s, cfg, 5, 0.9)
    assert s.lam[0, 0].item() == pytest.approx(3.0, rel=1e-3)
    # two mismatches: 3 * 0.04 = 0.12, then 0.12 * 0.04 -> clamped to 0.1
    _obs(s, cfg, BACKGROUND, 0.9)
    assert s.lam[0, 0].item() == pytest.approx(0.12, rel=1e-2)
    _obs(s, cfg, BACKGROUND, 0.9)
    assert s.lam[0, 0].item() == pytest.approx(0.1, rel=1e-2)
    # persistent contradiction wins despite the damping (likelihood ratio 720 x 0.1 per frame):
    # the surfel becomes background, after which background observations match and lambda grows.
    for _ in range(4):
        _obs(s, cfg, BACKGROUND, 0.9)
    lab, _ = current_labels(s.ids, s.probs)
    assert lab.item() == BACKGROUND
    assert s.lam[0, 0].item() > 0.1


def test_top_k_overflow_folds_least_probable_into_rest():
    cfg = LabellingConfig(theta_lambda=0.0, top_k=2)
    s = LabelState.empty(1, top_k=2)
    _obs(s, cfg, 3, 0.9)
    _obs(s, cfg, 7, 0.5)
    _obs(s, cfg, 9, 0.5)  # third distinct label: one of the explicit ones is folded in
    assert int((s.ids[0] != EMPTY_ID).sum()) == 2
    p = _p(s)
    assert p.sum().item() == pytest.approx(1.0, abs=2e-3)
    assert int(p.argmax()) == 3  # the strongest label survives


def test_vectorised_rows_and_instances():
    cfg = LabellingConfig()
    s = LabelState.empty(5)
    rows = torch.tensor([0, 2, 4])
    labels = torch.tensor([2, BACKGROUND, 2])
    fuse_observations(s, rows, labels, torch.tensor([0.9, 0.7, 0.9]), cfg, torch.tensor([11, 11, 12]))
    lab, prob = current_labels(s.ids, s.probs)
    assert lab.tolist() == [2, -1, BACKGROUND, -1, 2]
    # the cached top label agrees with the full computation
    assert s.top[:, 0].tolist() == [2, EMPTY_ID, BACKGROUND, EMPTY_ID, 2]
    assert s.top_p[[0, 2, 4], 0].float().tolist() == pytest.approx(prob[[0, 2, 4]].tolist(), abs=1e-3)
    assert prob[0].item() == pytest.approx(0.9, abs=1e-3)
    assert prob[2].item() == pytest.approx(0.7, abs=1e-3)
    assert s.instance[:, 0].tolist() == [11, 0, 0, 0, 12]
    # untouched rows stay uniform
    assert _p(s, 1)[0].item() == pytest.approx(1 / NUM_LABELS, rel=1e-3)


def test_bad_label_raises():
    s = LabelState.empty(1)
    with pytest.raises(ValueError, match="labels"):
        fuse_observations(s, torch.tensor([0]), torch.tensor([81]), torch.tensor([0.5]), LabellingConfig())


def test_fusion_through_strided_channel_views_matches_plain_state():
    # The map hands out channels as views of wider, over-allocated buffers: the packed row
    # gathers / writes must give the same state as plain tensors, and k = 3 (3-byte rows,
    # not packable) the same as the generic path.
    import numpy as np

    cfg = LabellingConfig()
    rng = np.random.default_rng(0)
    for k in (4, 3):
        n = 500
        plain = LabelState.empty(n, k)
        cap = torch.full((n + 100, k), EMPTY_ID, dtype=torch.uint8)
        probs = torch.zeros((n + 100, k), dtype=torch.float16)
        extra = [torch.zeros((n + 100, 1), dtype=d) for d in (torch.int32, torch.float16, torch.uint8, torch.float16)]
        extra[1].fill_(1.0)
        extra[2].fill_(EMPTY_ID)
        viewed = LabelState(cap[:n], probs[:n], extra[0][:n], extra[1][:n], extra[2][:n], extra[3][:n])
        for _ in range(8):
            rows = torch.from_numpy(rng.choice(n, 200, replace=False))
            lab = torch.from_numpy(rng.choice([1, 2, 5, BACKGROUND], 200))
            a = torch.from_numpy(rng.uniform(0.3, 0.95, 200).astype(np.float32))
            tid = torch.from_numpy(rng.integers(1, 4, 200))
            for s in (plain, viewed):
                fuse_observations(s, rows, lab, a, cfg, tid)
        for name in ("ids", "probs", "instance", "lam", "top", "top_p"):
            assert torch.equal(getattr(plain, name), getattr(viewed, name)), (k, name)
        assert (cap[n:] == EMPTY_ID).all() and (probs[n:] == 0).all()  # nothing written past the view
        assert (plain.top != EMPTY_ID).sum() > 300

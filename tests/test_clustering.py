"""Algorithm 4: Euclidean clustering with a Kd-tree keeps the largest cluster."""

import numpy as np
import pytest

from objectfusion.labelling.clustering import euclidean_clusters, largest_cluster_mask


def _blob(rng, centre, n, spread):
    return rng.normal(centre, spread, size=(n, 3))


@pytest.mark.parametrize("backend", ["scipy", "open3d"])
def test_keeps_the_largest_of_two_separated_clusters(backend):
    rng = np.random.default_rng(0)
    big = _blob(rng, (0, 0, 1), 400, 0.01)
    small = _blob(rng, (0.5, 0, 1), 150, 0.01)
    pts = np.concatenate([small, big])
    mask = largest_cluster_mask(pts, radius=0.02, backend=backend)
    assert mask[150:].all() and not mask[:150].any()
    assert len(np.unique(euclidean_clusters(pts, 0.02, backend))) >= 2


def test_chain_is_one_cluster_and_a_gap_splits_it():
    # points every 1 cm on a line, with one 5 cm gap after the 30th point
    x = np.concatenate([np.arange(30) * 0.01, 0.29 + 0.05 + np.arange(20) * 0.01])
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    labels = euclidean_clusters(pts, radius=0.015)
    assert len(np.unique(labels[:30])) == 1 and len(np.unique(labels[30:])) == 1 and labels[0] != labels[-1]
    assert largest_cluster_mask(pts, 0.015)[:30].all()
    assert len(np.unique(euclidean_clusters(pts, radius=0.06))) == 1


def test_min_size_and_errors():
    pts = np.random.default_rng(1).uniform(0, 10, size=(20, 3))  # all isolated at 1 mm
    assert not largest_cluster_mask(pts, 0.001, min_size=2).any()
    assert largest_cluster_mask(np.zeros((0, 3)), 0.1).shape == (0,)
    with pytest.raises(ValueError, match="radius"):
        euclidean_clusters(pts, 0.0)
    with pytest.raises(ValueError, match="backend"):
        euclidean_clusters(pts, 0.1, backend="flann")

"""colorize blends class colours over the image only where labelled: the result equals blending
every pixel and keeping the image where unlabelled, with white instance boundaries."""

import numpy as np

from objectfusion.labelling.segmentation import class_palette, colorize


def test_colorize_is_the_blend_where_labelled_and_the_image_elsewhere():
    rng = np.random.default_rng(3)
    cls = (rng.integers(1, 81, (12, 16)) * (rng.random((12, 16)) < 0.5)).astype(np.uint8)
    img = rng.integers(0, 256, (12, 16, 3)).astype(np.uint8)
    full = (0.6 * class_palette()[cls] + 0.4 * img).astype(np.uint8)
    expect = np.where((cls > 0)[..., None], full, img)
    assert np.array_equal(colorize(cls, None, img), expect)
    assert np.array_equal(colorize(cls), class_palette()[cls])
    # another weight: the blend table is built per alpha, from the same float formula
    other = np.where((cls > 0)[..., None], (0.3 * class_palette()[cls] + 0.7 * img).astype(np.uint8), img)
    assert np.array_equal(colorize(cls, None, img, alpha=0.3), other)
    inst = np.zeros((12, 16), np.int32)
    inst[:, 8:] = 5  # one boundary: columns 7 | 8, marked on column 8
    out = colorize(cls, inst, img)
    assert (out[:, 8] == 255).all()
    assert np.array_equal(out[:, :8], expect[:, :8]) and np.array_equal(out[:, 9:], expect[:, 9:])

"""Bayer CFA helpers."""

import numpy as np
import pytest

from simcapture.camera import cfa_index, cfa_masks, channel_means, mosaic, pattern_at


def test_rggb_layout():
    idx = cfa_index((4, 5), "RGGB")
    np.testing.assert_array_equal(idx[:2, :2], [[0, 1], [1, 2]])
    np.testing.assert_array_equal(idx[2:4, 2:4], [[0, 1], [1, 2]])
    assert idx.shape == (4, 5)
    m = cfa_masks((4, 4), "RGGB")
    assert m.sum(axis=(1, 2)).tolist() == [4, 8, 4]  # half the pixels are green
    assert np.all(m.sum(axis=0) == 1)


@pytest.mark.parametrize("p, tile", [("BGGR", [[2, 1], [1, 0]]), ("GRBG", [[1, 0], [2, 1]]), ("GBRG", [[1, 2], [0, 1]])])
def test_other_patterns(p, tile):
    np.testing.assert_array_equal(cfa_index((2, 2), p), tile)


def test_pattern_at_crop_offsets():
    assert pattern_at("RGGB", 0, 0) == "RGGB"
    assert pattern_at("RGGB", 0, 1) == "GRBG"
    assert pattern_at("RGGB", 1, 0) == "GBRG"
    assert pattern_at("RGGB", 1, 1) == "BGGR"
    full = cfa_index((6, 6), "RGGB")
    np.testing.assert_array_equal(full[1:, 1:], cfa_index((5, 5), pattern_at("RGGB", 1, 1)))


def test_mosaic_and_channel_means():
    rgb = np.zeros((4, 6, 3))
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 1.0, 2.0, 3.0
    raw = mosaic(rgb, "RGGB")
    assert raw[0, 0] == 1 and raw[0, 1] == 2 and raw[1, 1] == 3
    np.testing.assert_allclose(channel_means(raw, "RGGB"), [1, 2, 3])
    with pytest.raises(ValueError, match="RGGB"):
        mosaic(rgb, "XYZW")
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        mosaic(np.zeros((4, 4)), "RGGB")

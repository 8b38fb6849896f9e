"""Gray channel (kaot-spec.md §3.2) and the ``extract`` entry point."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.features import FeatureInputError, channels, default_kinds, extract
from tracker.features._backend import numba_available
from tracker.features.fhog import fhog_batch
from tracker.features.gray import gray_cells


def _random(shape, seed=0):
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def test_gray_is_the_cell_mean_of_weighted_bgr_over_255_minus_half():
    patches = _random((2, 20, 24, 3), seed=1)
    b, g, r = (patches[..., k].astype(np.float64) for k in range(3))
    per_pixel = (0.298936 * r + 0.587043 * g + 0.114021 * b) / 255.0 - 0.5
    expected = per_pixel.reshape(2, 5, 4, 6, 4).mean(axis=(2, 4))
    np.testing.assert_allclose(gray_cells(patches)[:, 0], expected, atol=1e-6, rtol=0)


def test_gray_input_is_intensity_over_255_minus_half():
    patch = _random((18, 13), seed=2)  # trailing rows/columns that do not fill a cell are ignored
    expected = (
        (patch[:16, :12].astype(np.float64) / 255.0 - 0.5).reshape(4, 4, 3, 4).mean(axis=(1, 3))
    )
    np.testing.assert_allclose(gray_cells(patch, batched=False)[0], expected, atol=1e-6, rtol=0)


def test_gray_of_black_and_white_patches_is_minus_and_plus_half():
    out = gray_cells(np.stack([np.zeros((8, 8, 3), np.uint8), np.full((8, 8, 3), 255, np.uint8)]))
    np.testing.assert_allclose(out[0], -0.5, atol=1e-6)
    np.testing.assert_allclose(out[1], 0.5, atol=1e-5)


def test_extract_stacks_gray_and_fhog_channel_first_and_contiguous():
    patches = _random((3, 64, 48, 3), seed=3)
    out = extract(patches, kinds=("gray", "fhog"))
    assert out.shape == (3, 32, 16, 12) and out.dtype == np.float32 and out.flags.c_contiguous
    np.testing.assert_array_equal(out[:, :1], gray_cells(patches))
    np.testing.assert_allclose(out[:, 1:], fhog_batch(patches), atol=0, rtol=0)


def test_extract_follows_the_order_of_kinds():
    patches = _random((1, 32, 32), seed=4)
    a = extract(patches, kinds=("gray", "fhog"))
    b = extract(patches, kinds=("fhog", "gray"))
    np.testing.assert_array_equal(a[:, 0], b[:, 31])
    np.testing.assert_array_equal(a[:, 1:], b[:, :31])


def test_channel_counts():
    assert channels(("gray", "fhog", "cn"), color=True) == 42
    assert channels(default_kinds(False), color=False) == 32
    assert channels(("fhog",), color=False) == 31
    with pytest.raises(FeatureInputError, match="gray"):
        channels(("cn",), color=False)


def test_cn_on_gray_patches_is_refused_with_a_clear_error():
    with pytest.raises(FeatureInputError, match="gray"):
        extract(_random((2, 32, 32)), kinds=("gray", "fhog", "cn"))


@pytest.mark.parametrize("kinds", [(), ("hog",), ("gray", "gray")])
def test_bad_kinds_raise(kinds):
    with pytest.raises(FeatureInputError):
        extract(_random((1, 32, 32, 3)), kinds=kinds)


def test_bad_patch_dtype_raises():
    with pytest.raises(FeatureInputError, match="uint8"):
        extract(np.zeros((1, 32, 32, 3), np.float64), kinds=("gray",))


@pytest.mark.skipif(not numba_available(), reason="numba not importable")
def test_extract_gives_the_same_stack_with_either_backend():
    patches = _random((5, 64, 64, 3), seed=11)
    a = extract(patches, backend="numpy")
    b = extract(patches, backend="numba")
    assert np.max(np.abs(a - b)) <= 1e-5


def test_extract_honours_the_no_numba_switch(monkeypatch):
    monkeypatch.setenv("KAOT_NO_NUMBA", "1")
    patches = _random((1, 32, 32, 3), seed=12)
    np.testing.assert_array_equal(extract(patches), extract(patches, backend="numpy"))

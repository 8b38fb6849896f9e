"""Colour names (kaot-spec.md §3.4, properties T15) and the project's own table."""

from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
import pytest

from tracker.features import FeatureInputError, extract
from tracker.features._backend import numba_available
from tracker.features.colornames import (
    COLOR_NAMES,
    cn_basis,
    cn_cells,
    cn_index,
    cn_table,
    name_probabilities,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _bgr(rgb):
    r, g, b = rgb
    return np.array([b, g, r], dtype=np.uint8)


def _load_script():
    path = ROOT / "scripts" / "make_cn_table.py"
    spec = importlib.util.spec_from_file_location("make_cn_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_table_has_the_documented_layout():
    table = cn_table()
    assert table.shape == (32768, 10) and table.dtype == np.float32
    assert np.all(np.isfinite(table))


def test_row_norms_are_at_most_that_of_a_centred_one_hot_vector():
    norms = np.linalg.norm(cn_table().astype(np.float64), axis=1)
    assert norms.max() <= np.sqrt(10 / 11) + 1e-6


def test_rows_decode_to_probability_vectors():
    p = cn_table().astype(np.float64) @ cn_basis().T + 1 / 11
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
    assert p.min() >= -1e-5 and p.max() <= 1 + 1e-5


def test_basis_is_orthonormal_and_orthogonal_to_ones():
    basis = cn_basis()
    np.testing.assert_allclose(basis.T @ basis, np.eye(10), atol=1e-12)
    np.testing.assert_allclose(basis.sum(axis=0), 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "rgb,index", [((255, 0, 0), 31), ((0, 255, 0), 992), ((0, 0, 255), 31744), ((0, 0, 0), 0)]
)
def test_index_of_pure_colours(rgb, index):
    assert int(cn_index(_bgr(rgb))) == index


def test_index_uses_int32_and_takes_bgr_input():
    pixels = np.array([[7, 200, 255], [255, 255, 255]], np.uint8)  # BGR
    idx = cn_index(pixels)
    assert idx.dtype == np.int32
    assert list(idx) == [31 + 32 * 25 + 1024 * 0, 32767]


@pytest.mark.parametrize("rgb", [(255, 0, 0), (12, 200, 90), (250, 250, 250), (90, 60, 30)])
def test_one_colour_patch_gives_the_table_row_in_every_cell(rgb):
    patch = np.broadcast_to(_bgr(rgb), (2, 24, 20, 3)).copy()
    out = cn_cells(patch)
    assert out.shape == (2, 10, 6, 5) and out.dtype == np.float32
    row = cn_table()[cn_index(_bgr(rgb))]
    np.testing.assert_allclose(out, np.broadcast_to(row[None, :, None, None], out.shape), atol=1e-6)


def test_cell_value_is_the_mean_of_its_pixels_rows():
    rng = np.random.default_rng(7)
    patch = rng.integers(0, 256, (1, 8, 12, 3), dtype=np.uint8)
    rows = cn_table()[cn_index(patch)].astype(np.float64)  # (1, 8, 12, 10)
    expected = rows.reshape(1, 2, 4, 3, 4, 10).mean(axis=(2, 4)).transpose(0, 3, 1, 2)
    np.testing.assert_allclose(cn_cells(patch), expected, atol=1e-6)


def test_channel_order_is_bgr_not_rgb():
    red_bgr = np.broadcast_to(_bgr((255, 0, 0)), (1, 8, 8, 3)).copy()
    probs = name_probabilities(red_bgr[0, 0, 0])
    assert COLOR_NAMES[int(np.argmax(probs))] == "red"
    # the same bytes read as RGB would be blue
    blue = name_probabilities(red_bgr[0, 0, 0][::-1].copy())
    assert COLOR_NAMES[int(np.argmax(blue))] == "blue"


CANONICAL = [
    ("red", (255, 0, 0)), ("red", (200, 30, 30)),
    ("green", (0, 255, 0)), ("green", (30, 150, 40)),
    ("blue", (0, 0, 255)), ("blue", (30, 60, 200)),
    ("yellow", (255, 255, 0)), ("yellow", (240, 220, 40)),
    ("orange", (255, 165, 0)), ("orange", (240, 120, 20)),
    ("purple", (128, 0, 128)), ("purple", (120, 50, 170)),
    ("pink", (255, 192, 203)), ("pink", (240, 120, 180)),
    ("brown", (139, 69, 19)), ("brown", (120, 80, 40)),
    ("black", (0, 0, 0)), ("black", (20, 20, 20)),
    ("white", (255, 255, 255)), ("white", (235, 235, 235)),
    ("grey", (128, 128, 128)), ("grey", (100, 100, 100)),
]  # fmt: skip


@pytest.mark.parametrize("name,rgb", CANONICAL)
def test_canonical_colours_get_their_own_name_most_probably(name, rgb):
    probs = name_probabilities(_bgr(rgb))
    assert COLOR_NAMES[int(np.argmax(probs))] == name


def test_extract_puts_colour_names_after_gray_and_fhog():
    rng = np.random.default_rng(3)
    patches = rng.integers(0, 256, (2, 40, 32, 3), dtype=np.uint8)
    out = extract(patches)
    assert out.shape == (2, 42, 10, 8) and out.dtype == np.float32 and out.flags.c_contiguous
    np.testing.assert_array_equal(out[:, 32:], cn_cells(patches))


def test_gray_patches_and_bad_input_are_refused():
    with pytest.raises(FeatureInputError, match="gray"):
        cn_cells(np.zeros((1, 8, 8), np.uint8))
    with pytest.raises(FeatureInputError, match="uint8"):
        cn_cells(np.zeros((1, 8, 8, 3), np.float32))
    with pytest.raises(FeatureInputError):
        cn_index(np.zeros((4, 4), np.uint8))
    with pytest.raises(FeatureInputError):
        cn_cells(np.zeros((1, 8, 8, 3), np.uint8), cell=5)


def test_table_is_reproduced_by_the_script():
    script = _load_script()
    assert (script.TEMPERATURE, script.BLUR_RGB) == (2.0, 8.0)  # the shipped parameters
    table, _ = script.build_table()
    assert np.max(np.abs(table.astype(np.float64) - cn_table())) <= 1e-6


def test_shipped_table_is_soft_like_the_classic_one():
    # A near one-hot table (mean top probability 0.73 over the bins, 0.79 on the grey axis)
    # made the colour names dominate the feature energy and hurt tracking (tracker/data/README).
    p = cn_table().astype(np.float64) @ cn_basis().T + 1 / 11
    assert p.max(axis=1).mean() < 0.6
    grey_axis = np.arange(32) * (1 + 32 + 1024)
    assert p[grey_axis].max(axis=1).mean() < 0.6
    assert np.linalg.norm(cn_table(), axis=1).max() < 0.93


def test_script_uses_the_same_basis_and_names_as_the_package():
    script = _load_script()
    assert tuple(script.COLOR_NAMES) == COLOR_NAMES
    np.testing.assert_array_equal(script.helmert_basis(), cn_basis())


@pytest.mark.skipif(not numba_available(), reason="numba not importable")
@pytest.mark.parametrize("shape", [(5, 252, 252, 3), (1, 37, 50, 3), (2, 8, 8, 3)])
def test_numba_and_numpy_colour_names_agree(shape):
    patches = np.random.default_rng(sum(shape)).integers(0, 256, shape, dtype=np.uint8)
    a = cn_cells(patches, backend="numpy")
    b = cn_cells(patches, backend="numba")
    assert np.max(np.abs(a - b)) <= 1e-6


def test_temperature_softens_the_names_but_keeps_each_colours_top_name():
    script = _load_script()
    lab, y, bw = script.training_set()
    rng = np.random.default_rng(11)
    query = script.srgb_to_lab(rng.uniform(0, 255, (200, 3)))
    sharp = script.class_probabilities(query, lab, y, bw, temperature=1.0)
    soft = script.class_probabilities(query, lab, y, bw, temperature=2.5)
    np.testing.assert_allclose(soft.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(np.argmax(soft, axis=1), np.argmax(sharp, axis=1))
    assert np.all(soft.max(axis=1) <= sharp.max(axis=1) + 1e-12)
    assert soft.max(axis=1).mean() < sharp.max(axis=1).mean() - 0.05


def test_rgb_smoothing_keeps_probability_rows_and_spreads_a_single_bin():
    script = _load_script()
    probs = np.full((32768, 11), 1e-9)
    probs[:, 3] = 1.0
    probs[5 + 32 * 6 + 1024 * 7] = np.eye(11)[8]  # one red bin in a grey volume
    probs /= probs.sum(axis=1, keepdims=True)
    out = script.rgb_blur(probs, 8.0)
    np.testing.assert_allclose(out.sum(axis=1), 1.0, atol=1e-12)
    assert out[5 + 32 * 6 + 1024 * 7, 8] < 0.5  # the spike is spread …
    assert out[6 + 32 * 6 + 1024 * 7, 8] > 0.01  # … onto its neighbours
    np.testing.assert_array_equal(script.rgb_blur(probs, 0.0), probs)

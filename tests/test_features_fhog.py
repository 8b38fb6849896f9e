"""FHOG (kaot-spec.md §3.3, properties T14): both backends, known answers, golden values."""

from __future__ import annotations

import importlib.util
import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.features import FeatureInputError
from tracker.features import fhog as fhog_mod
from tracker.features.fhog import fhog, fhog_batch, orientation_lut

ROOT = pathlib.Path(__file__).resolve().parents[1]
HAS_NUMBA = fhog_mod.numba_available()
needs_numba = pytest.mark.skipif(not HAS_NUMBA, reason="numba not importable")
BACKENDS = ["numpy", pytest.param("numba", marks=needs_numba)]


def _random(shape, seed=0):
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def _structured(h, w, channels, seed=1):
    """Edges in several directions, a disc, ramps, flat areas and mild noise."""
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:h, 0:w].astype(np.float64)
    layers = [
        255.0 * (c > w / 3) * (r < 2 * h / 3),
        255.0 * (((r - h / 2) ** 2 + (c - w / 2) ** 2) < (min(h, w) / 4) ** 2),
        127.0 + 120.0 * np.sin(0.3 * r + 0.17 * c),
        (3.0 * r + 2.0 * c) % 256,
    ]
    img = np.zeros((h, w, channels))
    for k in range(channels):
        img[..., k] = layers[k % 4] + 0.6 * layers[(k + 1) % 4]
    img += rng.normal(0.0, 3.0, img.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return img[..., 0] if channels == 1 else img


# ------------------------------------------------------------------------------ backends agree


@needs_numba
@pytest.mark.parametrize(
    "shape",
    [(2, 252, 252, 3), (1, 101, 67, 3), (3, 64, 64), (1, 9, 8, 3), (2, 250, 250), (1, 83, 130, 3)],
)
def test_numba_and_numpy_agree_on_random_patches(shape):
    patches = _random(shape, seed=sum(shape))
    a = fhog_batch(patches, backend="numpy")
    b = fhog_batch(patches, backend="numba")
    assert a.shape == b.shape
    assert np.max(np.abs(a - b)) <= 1e-5


@needs_numba
@pytest.mark.parametrize("h,w,channels", [(200, 200, 3), (77, 45, 3), (120, 96, 1), (31, 61, 1)])
def test_numba_and_numpy_agree_on_structured_patches(h, w, channels):
    patch = _structured(h, w, channels)
    a = fhog(patch, backend="numpy")
    b = fhog(patch, backend="numba")
    assert np.max(np.abs(a - b)) <= 1e-5
    assert a.max() > 0.1  # the patch really has structure


@needs_numba
def test_numba_writes_into_a_channel_slice_of_a_larger_array():
    patches = _random((2, 48, 40, 3), seed=5)
    stack = np.full((2, 40, 12, 10), -7.0, dtype=np.float32)
    fhog_batch(patches, backend="numba", out=stack[:, 3:34])
    np.testing.assert_allclose(stack[:, 3:34], fhog_batch(patches, backend="numpy"), atol=1e-5)
    assert np.all(stack[:, :3] == -7.0) and np.all(stack[:, 34:] == -7.0)


def test_batched_result_equals_per_patch_results():
    patches = _random((3, 40, 44, 3), seed=9)
    batch = fhog_batch(patches, backend="numpy")
    for k in range(3):
        np.testing.assert_array_equal(batch[k], fhog(patches[k], backend="numpy"))


# ------------------------------------------------------------------------------ T14 properties


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("h,w", [(252, 252), (101, 67), (9, 8), (63, 130)])
def test_shape_is_31_by_floor_cells(backend, h, w):
    out = fhog(_random((h, w, 3)), backend=backend)
    assert out.shape == (31, h // 4, w // 4)
    assert out.dtype == np.float32


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("value", [0, 77, 255])
def test_constant_image_gives_all_zeros(backend, value):
    assert np.all(fhog(np.full((40, 48, 3), value, np.uint8), backend=backend) == 0.0)
    assert np.all(fhog(np.full((40, 48), value, np.uint8), backend=backend) == 0.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_values_are_nonnegative_and_within_channel_bounds(backend):
    for patch in (_random((120, 120, 3), 3), _structured(120, 100, 3), _structured(64, 64, 1)):
        out = fhog(patch, backend=backend)
        assert out.min() >= 0.0
        assert out[:27].max() <= 0.4 + 1e-6
        assert out[27:].max() <= 0.85 + 1e-6


@pytest.mark.parametrize("backend", BACKENDS)
def test_intensity_inversion_swaps_opposite_bins_and_keeps_the_rest(backend):
    patch = _structured(96, 80, 3)
    a = fhog(patch, backend=backend)
    b = fhog(255 - patch, backend=backend)
    swap = [(o + 9) % 18 for o in range(18)]
    np.testing.assert_allclose(b[:18], a[swap], atol=1e-6, rtol=0)
    np.testing.assert_allclose(b[18:], a[18:], atol=1e-6, rtol=0)


def test_orientation_table_matches_the_atan2_formula():
    lut = orientation_lut().reshape(1021, 1021).astype(np.int64)
    a = np.arange(-510, 511, dtype=np.float64)
    ar, ac = np.meshgrid(a, a, indexing="ij")
    theta = np.mod(np.arctan2(ar, ac), 2 * np.pi)
    x = 18 * theta / (2 * np.pi) + 0.5
    expected = np.floor(x).astype(np.int64) % 18
    away = np.abs(x - np.round(x)) > 1e-9
    np.testing.assert_array_equal(lut[away], expected[away])
    # the only exact boundaries: vertical gradients, rounded half up (90° → 5, 270° → 14)
    assert lut[510 + 7, 510] == 5 and lut[510 - 7, 510] == 14
    assert np.count_nonzero(~away) == 2 * 510  # a_c = 0, a_r ≠ 0 only


def test_compiled_orientation_rule_gives_the_table_bin_of_every_gradient():
    pytest.importorskip("numba")
    from tracker.features._fhog_numba import orientation_bins

    a = np.arange(-510, 511, dtype=np.int64)
    ar, ac = np.meshgrid(a, a, indexing="ij")
    got = orientation_bins(ar.ravel(), ac.ravel())
    np.testing.assert_array_equal(got, orientation_lut())


# ------------------------------------------------------------------------------ known answers


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "make,sensitive_bin",
    [
        (lambda r, c: c >= 4, 0),  # dark → bright to the right: θ = 0°
        (lambda r, c: c < 4, 9),  # bright → dark to the right: θ = 180°
        (lambda r, c: r >= 4, 5),  # bright below: θ = 90°, a bin boundary, rounded up
        (lambda r, c: r < 4, 14),  # bright above: θ = 270°
    ],
)
def test_axis_aligned_step_edge_in_8x8_patch_gives_hand_computed_values(
    backend, make, sensitive_bin
):
    # Every pixel on the edge has M = 127.5; each of the 4 (corner) cells collects
    # 127.5 · 3.5/16 · (8/7)² = 36.43 in one bin. One block: ν = 1/(2·36.43), so v·ν = 0.5 and
    # every term clips at 0.2: orientation channels 4·0.2/2 = 0.4, texture 0.2357·0.2.
    r, c = np.mgrid[0:8, 0:8]
    patch = np.where(make(r, c), 255, 0).astype(np.uint8)
    out = fhog(patch, backend=backend)
    expected = np.zeros((31, 2, 2), np.float32)
    expected[sensitive_bin] = 0.4
    expected[18 + sensitive_bin % 9] = 0.4
    expected[27:] = 0.2357 * 0.2
    np.testing.assert_allclose(out, expected, atol=1e-6, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_vertical_step_edge_puts_energy_only_in_the_cells_next_to_it(backend):
    patch = np.zeros((64, 64, 3), np.uint8)
    patch[:, 32:] = 200  # edge between columns 31 and 32 → cell columns 7 and 8
    out = fhog(patch, backend=backend)
    energy = out.sum(axis=(0, 1))  # per cell column
    assert set(np.flatnonzero(energy)) == {7, 8}
    per_bin = out[:18].sum(axis=(1, 2))
    assert np.argmax(per_bin) == 0 and np.count_nonzero(per_bin) == 1
    assert np.count_nonzero(out[18:27].sum(axis=(1, 2))) == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_diagonal_edge_lands_in_the_40_degree_bin(backend):
    r, c = np.mgrid[0:64, 0:64]
    patch = np.where(r + c > 63, 220, 30).astype(np.uint8)  # gradient along (1, 1): θ = 45°
    out = fhog(patch, backend=backend)
    per_bin = out[:18].sum(axis=(1, 2))
    assert np.argmax(per_bin) == 2  # bin 2 spans [30°, 50°)


@pytest.mark.parametrize("backend", BACKENDS)
def test_colour_patch_uses_the_strongest_channel(backend):
    strong = _structured(48, 48, 1, seed=4)
    patch = np.stack([strong // 4, strong, strong // 3], axis=-1)  # channel 1 always strongest
    np.testing.assert_allclose(
        fhog(patch, backend=backend), fhog(strong, backend=backend), atol=1e-6, rtol=0
    )


# ------------------------------------------------------------------------------ golden values


def _load_golden_script():
    path = ROOT / "scripts" / "make_fhog_golden.py"
    spec = importlib.util.spec_from_file_location("make_fhog_golden", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("backend", BACKENDS)
def test_matches_golden_values_from_our_own_implementation(backend):
    script = _load_golden_script()
    golden = np.load(ROOT / "tests" / "data" / "fhog_golden.npz")
    for name, patch in script.golden_patches().items():
        np.testing.assert_allclose(fhog(patch, backend=backend), golden[name], atol=2e-6, rtol=0)


# ------------------------------------------------------------------------------ errors, backend


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((2, 32, 32, 3), np.float32),  # dtype
        np.zeros((2, 32, 32, 4), np.uint8),  # channels
        np.zeros((32,), np.uint8),  # rank
        np.zeros((2, 7, 32, 3), np.uint8),  # smaller than 2 cells
        np.zeros((0, 32, 32, 3), np.uint8),  # empty batch
        [[1, 2], [3, 4]],  # not an array
    ],
)
def test_bad_patches_raise_feature_input_error(bad):
    with pytest.raises(FeatureInputError):
        fhog_batch(bad)


def test_single_colour_patch_passed_as_batch_gets_a_helpful_message():
    with pytest.raises(FeatureInputError, match=r"patch\[None\]"):
        fhog_batch(np.zeros((64, 64, 3), np.uint8))


@pytest.mark.parametrize("cell", [3, 0, -4, 4.0, True])
def test_bad_cell_raises(cell):
    with pytest.raises(FeatureInputError):
        fhog(np.zeros((64, 64), np.uint8), cell=cell)


def test_unknown_backend_and_bad_out_raise():
    with pytest.raises(FeatureInputError, match="backend"):
        fhog(np.zeros((64, 64), np.uint8), backend="cuda")
    with pytest.raises(FeatureInputError, match="out"):
        fhog_batch(np.zeros((1, 64, 64), np.uint8), out=np.zeros((1, 31, 16, 16), np.float64))


def test_other_cell_sizes_agree_between_backends():
    patch = _structured(96, 72, 3)
    for cell in (2, 6, 8):
        a = fhog(patch, cell=cell, backend="numpy")
        assert a.shape == (31, 96 // cell, 72 // cell)
        if HAS_NUMBA:
            assert np.max(np.abs(a - fhog(patch, cell=cell, backend="numba"))) <= 1e-5


def test_env_var_forces_the_numpy_backend(monkeypatch):
    monkeypatch.setenv("KAOT_NO_NUMBA", "1")
    assert fhog_mod.active_backend() == "numpy"
    monkeypatch.setenv("KAOT_NO_NUMBA", "0")
    assert fhog_mod.active_backend() == ("numba" if HAS_NUMBA else "numpy")


@needs_numba
@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    h=st.integers(8, 70),
    w=st.integers(8, 70),
    color=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
    levels=st.sampled_from([2, 4, 256]),  # few grey levels: many exact magnitude ties
)
def test_backends_agree_on_arbitrary_sizes_and_content(h, w, color, seed, levels):
    rng = np.random.default_rng(seed)
    shape = (h, w, 3) if color else (h, w)
    patch = (rng.integers(0, levels, shape) * (255 // (levels - 1))).astype(np.uint8)
    a = fhog(patch, backend="numpy")
    b = fhog(patch, backend="numba")
    assert np.max(np.abs(a - b)) <= 1e-5


# ------------------------------------------------------------------------------ from the spec text


def _reference_fhog(img: np.ndarray, cell: int = 4) -> np.ndarray:
    """kaot-spec.md §3.3 written as plain loops, sharing nothing with the package code."""
    im = img.astype(np.float64)
    if im.ndim == 2:
        im = im[..., None]
    h, w, nch = im.shape
    g_c = np.empty_like(im)
    g_r = np.empty_like(im)
    g_c[:, 1:-1] = (im[:, 2:] - im[:, :-2]) / 2
    g_c[:, 0] = im[:, 1] - im[:, 0]
    g_c[:, -1] = im[:, -1] - im[:, -2]
    g_r[1:-1] = (im[2:] - im[:-2]) / 2
    g_r[0] = im[1] - im[0]
    g_r[-1] = im[-1] - im[-2]
    hb, wb = h // cell, w // cell
    r1 = np.zeros((hb, wb, 18))
    for r in range(hb * cell):
        for c in range(wb * cell):
            best, gr, gc = -1.0, 0.0, 0.0
            for ch in range(nch):
                m2 = g_r[r, c, ch] ** 2 + g_c[r, c, ch] ** 2
                if m2 > best:
                    best, gr, gc = m2, g_r[r, c, ch], g_c[r, c, ch]
            mag = math.sqrt(best)
            if gc == 0 and gr != 0:  # θ = 90°/270° exactly: ⌊4.5 + ½⌋ = 5, ⌊13.5 + ½⌋ = 14
                o = 5 if gr > 0 else 14
            else:
                theta = math.atan2(gr, gc) % (2 * math.pi)
                o = int(math.floor(18 * theta / (2 * math.pi) + 0.5)) % 18
            u = (c + 0.5) / cell - 0.5
            v = (r + 0.5) / cell - 0.5
            for i in range(hb):
                for j in range(wb):
                    if abs(u - j) < 1 and abs(v - i) < 1:
                        r1[i, j, o] += mag / cell**2 * (1 - abs(u - j)) * (1 - abs(v - i))
    for i in range(hb):
        for j in range(wb):
            if i in (0, hb - 1):
                r1[i, j] *= 8 / 7
            if j in (0, wb - 1):
                r1[i, j] *= 8 / 7
    r2 = r1[..., :9] + r1[..., 9:]
    energy = (r2**2).sum(axis=2)
    eps = 1e-4 / (4 * cell**4)

    def padded(a, b):  # ñ(a, b): the block grid n, padded by edge replication
        i, j = min(max(a - 1, 0), hb - 2), min(max(b - 1, 0), wb - 2)
        s = energy[i, j] + energy[i + 1, j] + energy[i, j + 1] + energy[i + 1, j + 1]
        return 1 / math.sqrt(s + eps)

    out = np.zeros((31, hb, wb))
    for i in range(hb):
        for j in range(wb):
            nus = [padded(i + 1, j + 1), padded(i, j + 1), padded(i + 1, j), padded(i, j)]
            for b, nu in enumerate(nus):
                t1 = np.minimum(r1[i, j] * nu, 0.2)
                out[:18, i, j] += 0.5 * t1
                out[18:27, i, j] += 0.5 * np.minimum(r2[i, j] * nu, 0.2)
                out[27 + b, i, j] = 0.2357 * t1.sum()
    return out


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "make",
    [
        lambda: _random((12, 16, 3), seed=21),
        lambda: _random((13, 18), seed=22),
        lambda: _structured(16, 14, 3, seed=23),
        lambda: (_random((12, 12), seed=24) // 128 * 255).astype(np.uint8),  # many vertical ties
        lambda: np.clip(_structured(17, 13, 1, seed=25).astype(int) // 8, 0, 255).astype(np.uint8),
    ],
)
def test_matches_a_loop_implementation_written_from_the_spec(backend, make):
    patch = make()
    expected = _reference_fhog(patch)
    got = fhog(patch, backend=backend)
    np.testing.assert_allclose(got, expected, atol=2e-6, rtol=0)
    # many values are below the clipped maximum: the comparison sees the bilinear weights
    assert np.mean((expected[:18] > 1e-3) & (expected[:18] < 0.39)) > 0.05

"""Property tests: metric invariants and box files that are garbage."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tracker.eval import metrics as m
from tracker.eval.otb import SequenceError, read_boxes

coords = st.floats(-200, 200, allow_nan=False)
sizes = st.floats(0.5, 100, allow_nan=False)
box = st.tuples(coords, coords, sizes, sizes)
boxes = st.lists(box, min_size=1, max_size=30)


@given(boxes, boxes)
def test_iou_is_in_unit_interval_and_symmetric(a, b):
    n = min(len(a), len(b))
    p, g = np.array(a[:n]), np.array(b[:n])
    o = m.ious(p, g)
    assert np.all((o >= 0) & (o <= 1 + 1e-12))
    np.testing.assert_allclose(o, m.ious(g, p), atol=1e-12)
    np.testing.assert_allclose(m.ious(g, g), 1.0)


@given(arrays(np.float64, st.integers(1, 40), elements=st.floats(0, 1)))
def test_success_curve_falls_and_auc_is_its_mean(overlaps):
    s = m.success_curve(overlaps)
    assert np.all(np.diff(s) <= 0) and s[-1] == 0.0
    assert m.success_auc(overlaps) == np.mean(s)


@given(arrays(np.float64, st.integers(1, 40), elements=st.floats(0, 500)))
def test_precision_curve_rises_and_matches_precision_at(errors):
    c = m.precision_curve(errors)
    assert np.all(np.diff(c) >= 0)
    assert c[20] == m.precision_at(errors, 20.0)


@settings(max_examples=200)
@given(st.text(alphabet=st.sampled_from(list("0123456789.,-\t eNaNinf\n")), max_size=80))
def test_any_box_file_either_loads_or_raises_a_sequence_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("boxes") / "gt.txt"
    path.write_text(text, encoding="utf-8")
    try:
        b = read_boxes(path)
    except SequenceError:
        return
    assert b.ndim == 2 and b.shape[1] == 4
    finite = np.all(np.isfinite(b), axis=1)
    assert np.all(b[finite, 2:] > 0)

"""The estimator's shortcuts accept and reject exactly what the plain computation does."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from follow.estimator import EstimatorError, _clearly_positive_definite, _cov2

entry = st.floats(-1e6, 1e6, allow_nan=False)


def _eig_accepts(a: np.ndarray) -> bool:
    return bool(np.linalg.eigvalsh(0.5 * (a + a.T)).min() > 0)


@settings(max_examples=2000, deadline=None)
@given(a=entry, b=entry, c=entry, d=entry)
def test_the_shortcut_accepts_only_matrices_eigvalsh_accepts(a, b, c, d):
    m = np.array([[a, b], [c, d]])
    if _clearly_positive_definite(m):
        assert _eig_accepts(m)


@settings(max_examples=500, deadline=None)
@given(s1=st.floats(1e-9, 1e6), s2=st.floats(1e-9, 1e6), angle=st.floats(0.0, 3.2),
       skew=st.floats(-1.0, 1.0))
def test_cov2_accepts_and_rejects_as_eigvalsh_does(s1, s2, angle, skew):
    # given covariances from nearly singular to well conditioned, and some just off symmetric
    c, s = np.cos(angle), np.sin(angle)
    u = np.array([[c, -s], [s, c]])
    m = u @ np.diag([s1, s2]) @ u.T + np.array([[0.0, skew], [-skew, 0.0]]) * s1 * 1e-3
    for cand in (m, -m, m - np.eye(2) * min(s1, s2) * 2.0):
        if _eig_accepts(cand):
            assert _cov2(cand, "r") is not None
        else:
            with pytest.raises(EstimatorError):
                _cov2(cand, "r")


def test_overflowing_entries_fall_back_to_eigvalsh():
    # given entries whose products overflow; then the shortcut declines and eigvalsh decides
    big = np.array([[1e300, 0.0], [0.0, 1e300]])
    assert not _clearly_positive_definite(big)
    assert _cov2(big, "r") is big or np.array_equal(_cov2(big, "r"), big)

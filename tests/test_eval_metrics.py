"""OTB metrics against hand-computed values."""

import numpy as np
import pytest

from tracker.eval import metrics as m

GT = np.array([[0, 0, 10, 10], [10, 10, 10, 10], [np.nan] * 4, [0, 0, 4, 4]], float)


def test_centre_error_skips_absent_frames_and_counts_missing_predictions_as_lost():
    pred = np.array([[3, 4, 10, 10], [10, 10, 10, 10], [0, 0, 1, 1], [np.nan] * 4], float)
    err = m.center_errors(pred, GT)
    np.testing.assert_allclose(err, [5.0, 0.0, np.inf])


def test_iou_hand_computed():
    pred = np.array([[5, 0, 10, 10], [10, 10, 10, 10], [0, 0, 1, 1], [2, 2, 4, 4]], float)
    np.testing.assert_allclose(m.ious(pred, GT), [50 / 150, 1.0, 4 / 28])


def test_curves_and_scalars():
    err = np.array([0.0, 10.0, 20.0, 30.0, np.inf])
    assert m.precision_at(err, 20) == pytest.approx(0.6)
    curve = m.precision_curve(err)
    assert curve[0] == pytest.approx(0.2) and curve[-1] == pytest.approx(0.8)
    ov = np.array([0.0, 0.5, 1.0])
    s = m.success_curve(ov)
    assert s[0] == pytest.approx(2 / 3)  # strictly greater than 0
    assert s[10] == pytest.approx(1 / 3)  # 0.5 is not > 0.5
    assert s[-1] == 0.0
    # AUC = mean over 21 thresholds: 0.5 counts for t in {0..0.45} (10), 1.0 for {0..0.95} (20).
    assert m.success_auc(ov) == pytest.approx((10 + 20) / 3 / 21)


def test_perfect_tracker_scores_one():
    gt = np.array([[5, 5, 20, 30]] * 7, float)
    s = m.summarize(gt, gt)
    assert s["precision20"] == 1.0
    assert s["auc"] == pytest.approx(20 / 21)
    assert s["scored_frames"] == 7


def test_shape_mismatch_is_a_clear_error():
    with pytest.raises(ValueError, match="pred has 2 boxes but gt has 4"):
        m.center_errors(np.zeros((2, 4)), GT)


def test_normalized_precision_hand_computed():
    gt = np.array([[0, 0, 10, 20], [0, 0, 10, 20]], float)
    # Centre shifted by (1, 0) px → 0.1 of the width; by (0, 8) px → 0.4 of the height.
    pred = np.array([[1, 0, 10, 20], [0, 8, 10, 20]], float)
    np.testing.assert_allclose(m.normalized_center_errors(pred, gt), [0.1, 0.4])
    # Thresholds 0, 0.01, ..., 0.5: 0.1 passes 41 of 51, 0.4 passes 11 of 51.
    assert m.normalized_precision(np.array([0.1, 0.4])) == pytest.approx((41 + 11) / 2 / 51)


def test_absent_ground_truth_frames_are_left_out_of_every_score():
    gt = np.array([[0, 0, 10, 10], [np.nan] * 4, [0, 0, 10, 10]], float)
    far = np.array([[0, 0, 10, 10], [500, 500, 10, 10], [0, 0, 10, 10]], float)
    s = m.summarize(far, gt)
    assert s["precision20"] == 1.0 and s["scored_frames"] == 2 and s["frames"] == 3
    assert s["mean_iou"] == pytest.approx(1.0)


def test_a_missing_prediction_scores_as_lost_in_precision_and_success():
    gt = np.array([[0, 0, 10, 10]] * 4, float)
    pred = gt.copy()
    pred[1] = np.nan
    s = m.summarize(pred, gt)
    assert s["precision20"] == pytest.approx(0.75)
    assert s["auc"] == pytest.approx(0.75 * 20 / 21)


def test_precision_curve_steps_at_each_integer_threshold():
    curve = m.precision_curve(np.array([0.5, 2.0, 49.5]))
    assert len(curve) == 51
    np.testing.assert_allclose(curve[[0, 1, 2, 49, 50]], [0, 1 / 3, 2 / 3, 2 / 3, 1])


def test_no_scored_frames_gives_nan_not_zero():
    gt = np.full((3, 4), np.nan)
    s = m.summarize(np.zeros((3, 4)), gt)
    assert np.isnan(s["precision20"]) and np.isnan(s["auc"]) and s["scored_frames"] == 0


def test_roc_auc_hand_computed_with_ties():
    # positives 0.9, 0.5; negatives 0.5, 0.1: pairs (0.9>0.5)=1, (0.9>0.1)=1, (0.5=0.5)=0.5,
    # (0.5>0.1)=1 → 3.5 / 4.
    assert m.roc_auc([0.9, 0.5, 0.5, 0.1], [True, True, False, False]) == pytest.approx(0.875)
    assert m.roc_auc([0.1, 0.2, 0.8, 0.9], [False, False, True, True]) == 1.0
    assert m.roc_auc([0.9, 0.8, 0.2, 0.1], [False, False, True, True]) == 0.0
    assert np.isnan(m.roc_auc([0.3, 0.4], [True, True]))
    with pytest.raises(ValueError, match="finite"):
        m.roc_auc([np.nan, 0.4], [True, False])

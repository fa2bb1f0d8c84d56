"""Learning-health signals: known values on hand-made maps."""

import numpy as np
import torch

from dasp import health
from dasp.geometry import disp_to_depth


def _gt(seed=0, n=2, h=8, w=12):
    rng = np.random.default_rng(seed)
    return rng.uniform(2.0, 50.0, (n, h, w))


def test_flat_map_has_zero_spread_and_is_called_flat():
    flat = np.full((3, 8, 12), 7.0)
    assert health.depth_spread(flat) == 0.0
    assert health.collapse_reason({"spread": 0.0, "saturated": 0.0}) == "flat"


def test_spread_is_std_over_mean_per_frame():
    frames = np.stack([np.array([[1.0, 3.0]]), np.array([[2.0, 2.0]])])  # std/mean: 0.5 and 0
    assert np.isclose(health.depth_spread(frames), 0.25)


def test_gt_as_prediction_has_correlation_one_and_scale_does_not_matter():
    gt = _gt()
    assert np.isclose(health.log_correlation(gt, gt), 1.0)
    assert np.isclose(health.log_correlation(3.0 * gt, gt), 1.0)
    assert np.isclose(health.log_correlation(1.0 / gt, gt), -1.0)


def test_correlation_ignores_pixels_without_gt_and_beyond_the_cap():
    gt = _gt()
    pred = gt.copy()
    gt[:, 0, :] = 0.0  # no measurement
    pred[:, 0, :] = 1e3  # would spoil the correlation if counted
    gt[:, 1, :] = 80.0  # beyond the 60 m cap
    pred[:, 1, :] = 1e-2
    assert np.isclose(health.log_correlation(pred, gt, cap=60.0), 1.0)


def test_saturation_counts_are_exact_on_a_hand_made_map():
    disp = torch.tensor([[0.001, 0.5, 0.995, 0.3], [0.01, 0.99, 0.2, 0.0]])
    # Outside (0.01, 0.99): 0.001, 0.995, 0.0 -> 3 of 8 (the bounds themselves are not saturated).
    assert health.saturated_share(disp) == 3 / 8
    assert health.collapse_reason({"spread": 0.001, "saturated": 0.995}) == "saturated"
    # A saturated map with structure is not collapsed (metric depth beyond 10 m saturates).
    assert health.collapse_reason({"spread": 0.3, "saturated": 1.0}) is None
    assert health.collapse_reason({"spread": 0.3, "saturated": 0.1}) is None


def test_sigmoid_of_depth_inverts_disp_to_depth():
    disp = torch.tensor([0.02, 0.3, 0.97], dtype=torch.float64)
    depth = disp_to_depth(disp, 0.1, 100.0)[1]
    assert torch.allclose(health.sigmoid_of_depth(depth, 0.1, 100.0), disp)


def test_constant_abs_rel_is_the_mean_relative_gap_to_the_median():
    gt = np.array([[[2.0, 4.0, 6.0]]])  # median 4: |2-4|/2 + 0 + |6-4|/6 over 3
    expected = (1.0 + 0.0 + 1 / 3) / 3
    assert np.isclose(health.constant_abs_rel(gt, cap=60.0), expected)
    signals = health.depth_health(np.ones_like(gt), gt)
    assert signals["spread"] == 0.0 and np.isclose(signals["const_abs_rel"], expected)

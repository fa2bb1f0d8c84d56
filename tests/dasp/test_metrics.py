"""Depth metrics: hand-computed values, median-scaling invariance, accumulation."""

import math

import numpy as np
import pytest
import torch

from dasp.metrics import (
    METRIC_NAMES,
    MetricAccumulator,
    compute_depth_metrics,
    format_metrics_table,
    resize_nearest,
)


def test_metrics_equal_hand_computed_values():
    # The 0 is no measurement. Valid pred [1, 2, 7]: median ratio 4 / 2 = 2 -> [2, 4, 14].
    gt = np.array([[2.0, 4.0], [8.0, 0.0]])
    pred = np.array([[1.0, 2.0], [7.0, 5.0]])
    m = compute_depth_metrics(gt, pred, 1e-3, 80.0)
    assert m["abs_rel"] == pytest.approx((6 / 8) / 3)
    assert m["sq_rel"] == pytest.approx((36 / 8) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt(36 / 3))
    assert m["rmse_log"] == pytest.approx(math.log(14 / 8) / math.sqrt(3))
    # max ratios [1, 1, 1.75]: 1.75 > 1.25**2 = 1.5625 and < 1.25**3 = 1.953.
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((2 / 3, 2 / 3, 1.0))
    assert set(m) == set(METRIC_NAMES)


def test_depth_cap_drops_far_pixels_and_prediction_is_clipped():
    # gt 50 is beyond the 40 m cap; valid gt [10, 20, 30], pred [1, 2, 100] -> x10 -> [10, 20, 1000] -> clip 40.
    gt = np.array([10.0, 20.0, 30.0, 50.0])[None]
    pred = np.array([1.0, 2.0, 100.0, 3.0])[None]
    m = compute_depth_metrics(gt, pred, 1e-3, 40.0)
    assert m["abs_rel"] == pytest.approx((10 / 30) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt(100 / 3))


def test_metrics_are_invariant_to_a_global_scale_and_take_torch():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0, 70, (24, 32))
    pred = gt * rng.uniform(0.7, 1.3, gt.shape)
    a = compute_depth_metrics(gt, pred, 1e-3, 60.0)
    b = compute_depth_metrics(
        torch.from_numpy(gt), torch.from_numpy(pred * 37.5)[None, None], 1e-3, 60.0
    )
    for k in METRIC_NAMES:
        assert a[k] == pytest.approx(b[k], rel=1e-9)
    assert a["abs_rel"] > 0.01
    unscaled = compute_depth_metrics(gt, pred * 37.5, 1e-3, 60.0, median_scaling=False)
    assert unscaled["abs_rel"] > 1.0


def test_prediction_of_another_size_is_resized_nearest():
    gt = np.full((4, 6), 5.0)
    pred = np.array([[1.0, 1.0], [1.0, 1.0]])
    assert compute_depth_metrics(gt, pred, 1e-3, 80.0)["abs_rel"] == pytest.approx(0.0)


def test_resize_nearest_repeats_pixels():
    pred = np.array([[1.0, 2.0], [3.0, 4.0]], dtype=np.float32)
    out = resize_nearest(pred, (4, 4))
    assert out.dtype == np.float32
    assert np.array_equal(
        out, np.array([[1, 1, 2, 2], [1, 1, 2, 2], [3, 3, 4, 4], [3, 3, 4, 4]], dtype=np.float32)
    )
    t = resize_nearest(torch.tensor(pred)[None, None], (1, 2))
    assert torch.equal(t, torch.tensor([[1.0, 2.0]]))


def test_no_valid_pixel_is_an_error():
    with pytest.raises(ValueError, match="no ground-truth pixel"):
        compute_depth_metrics(np.zeros((3, 3)), np.ones((3, 3)), 1e-3, 80.0)


def test_accumulator_means_and_merges_across_ranks():
    ms = [{k: float(i + j) for j, k in enumerate(METRIC_NAMES)} for i in range(5)]
    whole = MetricAccumulator()
    for m in ms:
        whole.add(m)
    rank0, rank1 = MetricAccumulator(), MetricAccumulator()
    for m in ms[:2]:
        rank0.add(m)
    for m in ms[2:]:
        rank1.add(m)
    summed = rank0.to_tensor() + rank1.to_tensor()  # what an all-reduce SUM gives
    merged = MetricAccumulator.from_tensor(summed)
    assert merged.count == 5
    assert merged.mean() == pytest.approx(whole.mean())
    assert whole.mean()["abs_rel"] == pytest.approx(2.0)
    restored = MetricAccumulator.from_state_dict(rank0.state_dict()).merge(rank1)
    assert restored.mean() == pytest.approx(whole.mean())
    with pytest.raises(ValueError, match="no image"):
        MetricAccumulator().mean()
    with pytest.raises(KeyError, match="a3"):
        whole.add({k: 0.0 for k in METRIC_NAMES[:-1]})


def test_markdown_table_lists_each_cap():
    m = {k: 0.1234 for k in METRIC_NAMES}
    table = format_metrics_table({40: m, 60: m})
    lines = table.splitlines()
    assert lines[0].startswith("| Method | Cap | Abs Rel")
    assert len(lines) == 4
    assert lines[2] == "| DASP | 40 m | " + " | ".join(["0.123"] * 7) + " |"

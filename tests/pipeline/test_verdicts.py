"""The verdict table on known per-seed ratios: the interval, the count and each verdict."""

import numpy as np
import pytest

from pipeline.study.config import ClaimConfig, StudyConfig
from pipeline.study.verdicts import bootstrap_interval, t_interval, verdict, verdicts_markdown


def _claim(**kw):
    return ClaimConfig(**{"claim": "STLM helps", "better": "a", "worse": "b", "source": "Table III #3 vs #1",
                          "paper_better": 0.172, "paper_worse": 0.178, **kw})


def test_the_bootstrap_interval_brackets_the_mean_and_collapses_on_equal_differences():
    low, high = bootstrap_interval([-0.1, -0.2, -0.3])
    assert -0.3 <= low < -0.2 < high <= -0.1
    assert bootstrap_interval([0.05, 0.05, 0.05]) == pytest.approx((0.05, 0.05))
    rng = np.random.default_rng(1)
    noisy = list(rng.normal(0.0, 1.0, 200))
    low, high = bootstrap_interval(noisy)
    assert low < np.mean(noisy) < high and high - low == pytest.approx(2 * 1.645 / np.sqrt(200), rel=0.15)


def test_the_t_interval_on_known_values():
    low, high = t_interval([-0.1, -0.2, -0.3])  # mean -0.2, sd 0.1, se 0.0577, t(2) 2.920
    assert (low, high) == pytest.approx((-0.2 - 0.16859, -0.2 + 0.16859), abs=1e-4)
    # The 2026-12-22 pair the bootstrap called reproduced, with a seed reversed: not separable.
    low, high = t_interval([0.054, -0.290, -0.110])
    assert low < 0 < high
    assert bootstrap_interval([0.054, -0.290, -0.110])[1] < 1e-3


def test_each_verdict_from_known_ratios():
    health = {"a": {"0": {"spread": 0.02}, "1": {"spread": 0.03}, "2": {"spread": 0.4}}}
    holds = verdict(_claim(), {"a": {"0": 0.4, "1": 0.5, "2": 0.45}, "b": {"0": 0.6, "1": 0.7, "2": 0.65}}, health)
    assert holds["verdict"] == "reproduced" and holds["holds_on"] == "3 of 3"
    assert holds["mean_diff"] == pytest.approx(-0.2) and holds["interval"][1] < 0
    reversed_ = verdict(_claim(), {"a": {"0": 0.9, "1": 0.95, "2": 0.8}, "b": {"0": 0.6, "1": 0.7, "2": 0.65}}, health)
    assert reversed_["verdict"] == "reversed" and reversed_["holds_on"] == "0 of 3"
    assert reversed_["spread"]["a"] == {"0": 0.02, "1": 0.03, "2": 0.4}  # why: flat depth on two seeds
    mixed = verdict(_claim(), {"a": {"0": 0.4, "1": 0.8, "2": 0.45}, "b": {"0": 0.6, "1": 0.7, "2": 0.65}}, health)
    assert mixed["verdict"] == "not separable at this budget" and mixed["holds_on"] == "2 of 3"
    # Only the seeds both rows ran are paired; one seed gives no interval.
    lone = verdict(_claim(), {"a": {"0": 0.4, "3": 0.1}, "b": {"0": 0.6, "1": 0.7}}, health)
    assert lone["seeds"] == ["0"] and lone["verdict"] == "one seed: no interval"
    assert verdict(_claim(), {"a": {}, "b": {"0": 0.6}}, health)["verdict"] == "not run"
    nan = verdict(_claim(), {"a": {"0": float("nan"), "1": 0.5}, "b": {"0": 0.6, "1": 0.7}}, health)
    assert nan["verdict"] == "no number on seed(s) 0 (a run diverged)" and nan["interval"] is None
    md = "\n".join(verdicts_markdown([holds, reversed_], {"a": "#3 STLM", "b": "#1 plain D"}))
    assert "| STLM helps | #3 STLM vs #1 plain D | 0.172 vs 0.178 | 0.400, 0.500, 0.450 vs" in md
    assert "reversed; depth spread per seed: #3 STLM 0.02, 0.03, 0.40" in md


def test_a_claim_naming_a_missing_row_is_refused():
    with pytest.raises(ValueError, match="claims name rows that are not in the study: p9"):
        StudyConfig.model_validate({"rows": [{"name": "a"}], "claims": [{"claim": "x", "better": "a", "worse": "p9"}]})

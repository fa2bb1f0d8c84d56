"""The search's objective across seeds, its refusals of a bad space, and PBT's clamp: no Ray."""

from __future__ import annotations

import math
import os

import pytest
import torch

from dasp.config import MethodConfig
from dasp.schedule import make_discriminator_scheduler, make_scheduler
from dasp.step import apply_optimizer_settings
from pipeline.config import ConfigError
from pipeline.tune.config import TuneConfig, load_tune_config
from pipeline.tune.objective import aggregate, seed_score, trial_metrics
from pipeline.tune.search import clamp_to_space
from tests.conftest import REPO_ROOT
from tests.pipeline.conftest import write_search


def _m(best, last, const=0.8, step=50):
    return {"best_val_abs_rel_60": best, "val_abs_rel_60": last, "val_const_abs_rel_60": const, "step": step}


def test_seed_scores_are_ratios_to_the_constant_and_a_flat_seed_is_penalised_not_dropped():
    m = _m(0.4, 0.6)
    assert seed_score(m, "best", 1.0) == pytest.approx(0.5)
    assert seed_score(m, "last", 1.0) == pytest.approx(0.75)
    assert seed_score(m, "best_and_last", 1.0) == pytest.approx(0.625)
    nan = _m(float("nan"), float("nan"))
    assert seed_score(nan, "best_and_last", 1.0) == 1.0  # NaN: the constant's ratio
    assert seed_score(_m(float("inf"), 0.4), "best_and_last", 2.0) == pytest.approx(0.5 * (2.0 + 0.5))
    assert seed_score({"step": 1}, "best", 1.5) == 1.5  # no validation at all
    assert aggregate([0.5, 0.9], "mean") == pytest.approx(0.7)
    assert aggregate([0.5, 0.9], "worst") == pytest.approx(0.9)
    assert aggregate([0.5, 0.9], "mean_plus_std", 2.0) == pytest.approx(0.7 + 2 * 0.2)

    cfg = TuneConfig(seeds_per_trial=2, workers_per_trial=1, objective="mean", seed_score="best")
    out = trial_metrics(cfg, [0, 1], [_m(0.4, 0.6), _m(float("nan"), float("nan"))])
    assert out["objective"] == pytest.approx(0.75) and math.isfinite(out["objective"])  # the NaN seed counts
    assert out["seed0/score"] == pytest.approx(0.5) and out["seed1/score"] == 1.0
    assert out["seed0/last_ratio"] == pytest.approx(0.75) and out["step"] == 50
    assert out["val_abs_rel_60"] == pytest.approx(0.6)  # the mean over the seeds that have one


def _cfg(tmp_path, **extra):
    return write_search(tmp_path, "/nonexistent", f"sqlite:///{tmp_path}/m.db", "bad", 2, **extra)


def test_a_bad_space_fails_fast_in_one_line_naming_the_key(tmp_path):
    path = _cfg(tmp_path)  # a night-baseline base job
    cases = {
        # a weight whose term is off in the base: named with its switch
        "space.method.loss.lambda_geom={type: uniform, lower: 0.1, upper: 1}":
            r"space\.method\.loss\.lambda_geom does nothing: method\.loss\.use_geom is false",
        # the adversarial branch's keys in a stage without it
        "space.method.loss.weight_g={type: loguniform, lower: 0.01, upper: 0.3}":
            r"space\.method\.loss\.weight_g does nothing: stage night_baseline has no adversarial branch",
        # a bound outside the field's range
        "space.method.optim.beta1_d={type: uniform, lower: 0.3, upper: 1.5}": r"space\.method\.optim\.beta1_d: value 1\.5",
        "seeds_per_trial=0": r"seeds_per_trial",
        # a loss weight where the stage trains Monodepth2's own loss
        "space.method.loss.lambda_proj={type: uniform, lower: 0.1, upper: 1}":
            r"lambda_proj does nothing: stage night_baseline trains Monodepth2's own loss",
        "space.method.loss.lamda_photo={type: uniform, lower: 0.1, upper: 1}": r"unknown key 'method\.loss\.lamda_photo'",
    }
    for override, message in cases.items():
        extra = ["method.loss.baseline_loss=dasp", "method.loss.use_geom=false"] if "lambda_geom" in override else []
        with pytest.raises(ConfigError, match=message) as err:
            load_tune_config(path, [override, *[f"job.{e}" for e in extra]])
        assert "\n" not in str(err.value), str(err.value)
    # PBT beside a search algorithm, and more seeds than an in-process trial takes
    with pytest.raises(ConfigError, match="scheduler: pbt cannot be combined with search: optuna"):
        load_tune_config(path, ["scheduler=pbt", "search=optuna"])
    with pytest.raises(ConfigError, match="seeds_per_trial: 2 needs trials trained in their own process"):
        load_tune_config(path, ["seeds_per_trial=2", "workers_per_trial=2"])
    with pytest.raises(ConfigError, match="must divide pbt.perturbation_interval"):
        load_tune_config(path, ["scheduler=pbt", "search=random", "pbt.perturbation_interval=1",
                                "job.train.checkpoint_every=4"])
    # A weight is live where its switch is searched too.
    ok = load_tune_config(path, ["job.method.loss.baseline_loss=dasp", "job.method.loss.use_geom=false",
                                 "space.method.loss.use_geom={type: choice, values: [true, false]}",
                                 "space.method.loss.lambda_geom={type: uniform, lower: 0.1, upper: 1}"])
    assert "method.loss.lambda_geom" in ok.space


def test_the_default_search_is_live_and_at_the_studys_budget():
    cfg = load_tune_config(os.path.join(REPO_ROOT, "jobs/configs/tune.yaml"))
    from pipeline.tune.config import base_job

    job = base_job(cfg)
    assert (job.method.model.height, job.method.model.width, job.train.max_steps) == (64, 160, 300)
    assert cfg.seeds_per_trial >= 2 and cfg.num_samples >= 24
    wg = cfg.space["method.loss.weight_g"]
    assert wg.type == "loguniform" and wg.lower < 0.01 and wg.upper <= 0.31  # where depth was measured to learn
    for key, paper in [("lambda_photo", 0.7), ("lambda_smooth", 0.1), ("lambda_geom", 0.5), ("lambda_proj", 0.5)]:
        d = cfg.space[f"method.loss.{key}"]
        assert d.lower < paper < d.upper, key
    for switch in ("use_geom", "proj_trains_pose"):
        assert cfg.space[f"method.loss.{switch}"].values == [True, False] or \
            set(cfg.space[f"method.loss.{switch}"].values) == {True, False}


def test_pbt_perturbations_stay_inside_the_space():
    bounds = {"a": (0.1, 1.0, False), "n": (0, 30, True)}
    assert clamp_to_space({"a": 1.2, "n": 36.0, "other": "x"}, bounds) == {"a": 1.0, "n": 30, "other": "x"}
    assert clamp_to_space({"a": 0.05, "n": 7.4}, bounds) == {"a": 0.1, "n": 7}


def test_restored_optimisers_take_the_configs_rates_and_betas():
    """After a PBT exploit the loaded Adam and LambdaLR state carry the old trial's rates;
    with the trial's own settings, re-applying them changes nothing."""
    net, disc = torch.nn.Linear(3, 2), torch.nn.Linear(2, 1)
    old = MethodConfig.model_validate({"optim": {"lr_peak": 1e-4, "lr_d": 2e-4, "beta1_d": 0.5, "warmup_steps": 4}})
    new = MethodConfig.model_validate({"optim": {"lr_peak": 3e-4, "lr_d": 5e-5, "beta1_d": 0.8, "warmup_steps": 4}})

    def build(cfg):
        g = torch.optim.Adam(net.parameters(), lr=cfg.optim.lr_peak)
        d = torch.optim.Adam(disc.parameters(), lr=cfg.optim.lr_d, betas=(cfg.optim.beta1_d, 0.999))
        return g, d, make_scheduler(g, 10, cfg.optim), make_discriminator_scheduler(d, 10, cfg.optim)

    g, d, sg, sd = build(old)
    for _ in range(6):  # past the warm-up
        g.step()
        d.step()
        sg.step()
        sd.step()
    state = [x.state_dict() for x in (g, d, sg, sd)]
    lr_before = g.param_groups[0]["lr"]
    g2, d2, sg2, sd2 = build(old)
    for x, st in zip((g2, d2, sg2, sd2), state, strict=True):
        x.load_state_dict(st)
    apply_optimizer_settings(g2, d2, sg2, sd2, old)  # its own settings: nothing changes
    assert g2.param_groups[0]["lr"] == lr_before and d2.param_groups[0]["betas"] == (0.5, 0.999)
    g3, d3, sg3, sd3 = build(new)
    for x, st in zip((g3, d3, sg3, sd3), state, strict=True):
        x.load_state_dict(st)
    assert g3.param_groups[0]["lr"] == pytest.approx(1e-4)  # the loaded state's
    apply_optimizer_settings(g3, d3, sg3, sd3, new)
    assert g3.param_groups[0]["lr"] == pytest.approx(3e-4) and d3.param_groups[0]["lr"] == pytest.approx(5e-5)
    assert d3.param_groups[0]["betas"] == (0.8, 0.999)
    sg3.step()
    sd3.step()
    assert g3.param_groups[0]["lr"] == pytest.approx(3e-4) and d3.param_groups[0]["lr"] == pytest.approx(5e-5)


def test_progress_counts_every_report_and_tracks_the_best_latest_objective(tmp_path):
    """The cost curve: reports in timestamp order, eval_every x seeds steps each; the incumbent is
    the best of the trials' latest objectives (a trial that got worse is no longer the best), as
    the final ranking uses; a report without a timestamp is left out."""
    from pipeline.tune.report import TrialRow, best_at, plot_progress, progress

    def row(tid, reports):
        return TrialRow(tid, "completed", len(reports), 0, reports[-1][1], {},
                        history=[{"step": 50.0 * (i + 1), "objective": v, **({"timestamp": t} if t else {})}
                                 for i, (t, v) in enumerate(reports)])

    rows = [row("a", [(10, 0.9), (30, 0.5), (50, 0.7)]),
            row("b", [(20, 0.8), (40, float("nan")), (60, 0.6)]),
            row("c", [(None, 0.1)])]
    curve = progress(rows, eval_every=50, num_seeds=2)
    assert [p["training_steps"] for p in curve] == [100, 200, 300, 400, 500, 600]
    assert [(p["best_trial"], p["best"]) for p in curve] == [
        ("a", 0.9), ("b", 0.8), ("a", 0.5), ("a", 0.5), ("a", 0.7), ("b", 0.6)]
    assert best_at(curve, 450)["best"] == 0.5 and best_at(curve, 99) is None
    plot_progress({"asha": curve, "pbt": curve[:3]}, 300, str(tmp_path / "p.png"))
    assert (tmp_path / "p.png").stat().st_size > 1000
    from benchmarks.compare_searches import compare

    both = compare({"asha": {"progress": curve}, "pbt": {"progress": curve[:3]}})
    assert both["equal_training_steps"] == 300
    assert both["searches"]["asha"]["at_equal_steps"]["best"] == 0.5
    assert both["searches"]["asha"]["at_end"]["best"] == 0.6
    with pytest.raises(SystemExit, match="old: its trials.json has no progress"):
        compare({"old": {"progress": []}, "pbt": {"progress": curve}})

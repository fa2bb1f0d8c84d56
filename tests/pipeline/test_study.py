"""The quality-study harness (issue 9) on a 2-row, 1-seed, 4-step study at 64x96."""

import json

import pytest
import yaml

pytestmark = [pytest.mark.timeout(420), pytest.mark.slow]  # trains rows and a teacher


def _study(tmp_path, data_url, teacher):
    from pipeline.study.config import StudyConfig

    return StudyConfig.model_validate({
        "name": "t",
        "base_overrides": {"method": {"model": {"height": 64, "width": 96},
                                      "optim": {"batch_size": 2, "warmup_steps": 1, "decay_epochs": []}},
                           "train": {"max_steps": 4, "eval_every": 2, "checkpoint_every": 4, "log_every": 2},
                           "data": {"reader": {"num_workers": 0}, "loader_workers": 0},
                           "eval": {"max_val_samples": 4, "num_pictures": 1},
                           "tracking": {"log_model": False}},
        "seeds": [0],
        "output": str(tmp_path / "study"),
        "data": {"windows_url": data_url, "teacher_checkpoint": teacher},
        "grid": {"num_frames": 2, "stride": 1},
        "rows": [
            {"name": "baseline", "overrides": {"stage": "night_baseline",
                                               "method": {"loss": {"use_proj": False, "use_geom": False}}},
             "table1": "Monodepth2 (night-only)"},
            {"name": "full", "overrides": {"stage": "dasp"}, "table1": "DASP", "table2": True, "table3": 8},
        ],
        "claims": [{"claim": "DASP beats the baseline", "better": "full", "worse": "baseline",
                    "paper_better": 0.164, "paper_worse": 0.580}],
    })


def _runs(study):
    import mlflow

    client = mlflow.MlflowClient(study.tracking_uri)
    exp = client.get_experiment_by_name(study.experiment)
    return client.search_runs([exp.experiment_id], max_results=1000)


def test_study_runs_reports_and_reuses(tmp_path, tiny_local_dataset, random_teacher, monkeypatch, capsys):
    from pipeline.study import report as study_report
    from pipeline.study import run as study_mod
    from pipeline.study.config import Study

    cfg = _study(tmp_path, tiny_local_dataset, random_teacher)
    out = study_mod.run_study(cfg)
    st = Study(cfg)

    # Tables: Table I has both methods at 40 and 60 m; Tables II and III the full row.
    t1 = out["table1"]
    assert [(r["method"], r["max_depth"]) for r in t1] == [
        ("Monodepth2 (night-only)", "40m"), ("DASP", "40m"), ("Monodepth2 (night-only)", "60m"), ("DASP", "60m")]
    for r in t1:
        assert set(study_report.METRICS) <= set(r) and r["abs_rel"]["n"] == 1 and r["abs_rel"]["mean"] > 0
    assert [(r["#"], r["proj"], r["stlm"], r["aslm"]) for r in out["table3"]] == [(8, True, True, True)]
    assert [r["frames"] for r in out["table2"]] == [3]
    assert set(out["table2"][0]) >= set(study_report.TABLE2_METRICS)
    md = (st.out / "tables.md").read_text()
    assert "## Table I" in md and "| Monodepth2 (night-only) | 60m |" in md
    assert "| 8 | ✓ | ✓ | ✓ |" in md and "| Frame(3) |" in md
    assert json.loads((st.out / "tables.json").read_text())["table3"][0]["row"] == "full"
    assert (st.out / "val_curve.png").stat().st_size > 0 and (st.out / "grid.png").stat().st_size > 0
    assert "## Sanity references" in md and out["sanity"]["constant_depth"]["60"]["abs_rel"] > 0
    assert out["sanity"]["constant_depth_day"]["60"]["abs_rel"] > 0

    # The diagnostics, read back from MLflow: both domains of every row, the game of the DASP row.
    gap = {(g["row"], g["domain"]): g for g in out["domain_gap"]}
    assert set(gap) == {(r, d) for r in ("baseline", "full") for d in ("night", "day")}
    night = gap["full", "night"]
    assert night["ratio"]["mean"] == pytest.approx(night["abs_rel_60"]["mean"] / night["constant"]["mean"])
    assert night["constant"]["mean"] == pytest.approx(out["sanity"]["constant_depth"]["60"]["abs_rel"])
    assert set(out["adversarial"]) == {"full"}
    assert out["adversarial"]["full"]["train/d_real"]["steps"] == [2, 4]  # log_every = eval_every = 2
    assert out["adversarial"]["full"]["train/grad_ratio"]["final"]["mean"] > 0
    assert {"priors (teacher on day)", "night GT", "day teacher on night"} <= set(out["normalisation"])
    for figure in ("domain_gap.png", "adversarial.png", "normalisation.png"):
        assert (st.out / figure).stat().st_size > 0
    assert "## Domain gap" in md and "## Inside the adversarial game" in md

    # Per seed: every row over the constant on the same frames, and paired with the baseline's seed.
    seeds, const = out["per_seed"], out["sanity"]["constant_depth"]["60"]["abs_rel"]
    assert seeds["baseline"] == "baseline" and seeds["constant_abs_rel_60"] == pytest.approx(const)
    ratio = {n: out["rows"][n]["test"]["60"]["abs_rel"]["mean"] / const for n in ("baseline", "full")}
    assert seeds["rows"]["full"]["ratio"] == {"0": pytest.approx(ratio["full"])}
    assert seeds["rows"]["full"]["over_baseline"] == {"0": pytest.approx(ratio["full"] / ratio["baseline"])}
    assert seeds["rows"]["full"]["minus_baseline"] == {"0": pytest.approx(ratio["full"] - ratio["baseline"])}
    assert seeds["rows"]["baseline"]["over_baseline"] == {}  # not paired with itself
    # The final checkpoint beside the reported one: its own test metrics, over the same constant.
    for name in ("baseline", "full"):
        res = json.loads(st.result_path(name, 0).read_text())
        final = res["test_final"]["60"]["abs_rel"] / const
        assert seeds["rows"][name]["final_ratio"] == {"0": pytest.approx(final)}
        assert seeds["rows"][name]["final_over_best"] == {"0": pytest.approx(final / seeds["rows"][name]["ratio"]["0"])}
        if res["final_checkpoint"] == res["checkpoint"]:
            assert res["test_final"] == res["test"]
    assert "## Final against best checkpoint" in md
    assert "## Per seed" in md
    # The verdict table: one seed here, so the claim's line has its ratios but no interval.
    (line,) = out["verdicts"]
    assert line["better_ratio"] == {"0": pytest.approx(ratio["full"])} and line["verdict"] == "one seed: no interval"
    cost = out["compute"]  # each row's one run, at the runner's threads (1)
    assert cost["rows"]["full"]["runs"] == 1 and cost["rows"]["full"]["seconds"] > 0
    assert cost["core_hours"] == pytest.approx(sum(r["seconds"] for r in cost["rows"].values()) / 3600)
    runs = sum(r["runs"] for r in cost["rows"].values())
    assert runs >= 2 and "## Compute" in md and f"| all rows | {runs} | {cost['seconds'] / 60:.1f} |" in md
    assert "## Verdicts: the paper's claims" in md and "| DASP beats the baseline | full vs baseline | 0.164 vs 0.580 |" in md
    assert f"| full | {ratio['full']:.3f} | {ratio['full']:.3f} | {ratio['full'] / ratio['baseline']:.2f} |" in md

    # One MLflow experiment; every run tagged with its row and seed.
    runs = _runs(st)
    tagged = {(r.data.tags.get("dasp.study_row"), r.data.tags.get("dasp.seed")) for r in runs}
    assert {("baseline", "0"), ("full", "0")} <= tagged
    for name in ("baseline", "full"):
        res = json.loads(st.result_path(name, 0).read_text())
        assert res["steps"] == 4 and "60" in res["test"]
        run = next(r for r in runs if r.info.run_id == res["run_id"])
        assert "test/abs_rel_60" in run.data.metrics and "val/abs_rel_60" in run.data.metrics

    # Re-run: both rows reused; nothing trains, no result file is rewritten, no new run.
    mtimes = {n: st.result_path(n, 0).stat().st_mtime_ns for n in ("baseline", "full")}
    n_runs = len(runs)

    def no_training(*a, **k):
        raise AssertionError("the re-run trained")

    import pipeline.train.driver

    monkeypatch.setattr(pipeline.train.driver, "train", no_training)
    monkeypatch.setattr(study_mod, "run_unit", no_training)
    again = study_mod.run_study(cfg)
    assert {n: st.result_path(n, 0).stat().st_mtime_ns for n in ("baseline", "full")} == mtimes
    assert len(_runs(st)) == n_runs
    assert again["table1"][0]["abs_rel"]["mean"] == t1[0]["abs_rel"]["mean"]

    # A row file from before final checkpoints were scored gets the same figures, once.
    path = st.result_path("full", 0)
    written = json.loads(path.read_text())
    path.write_text(json.dumps({k: v for k, v in written.items() if k != "test_final"}))
    assert study_mod.score_final_checkpoints(st) == 1 and study_mod.score_final_checkpoints(st) == 0
    assert json.loads(path.read_text())["test_final"] == written["test_final"]

    # `dasp study --prepare-only` on the same study: the data, teacher and priors are there;
    # it says where and trains nothing (train is still the refusing stand-in).
    from pipeline.cli import main

    (tmp_path / "study.yaml").write_text(yaml.safe_dump(cfg.model_dump(mode="json")))
    capsys.readouterr()
    assert main(["study", "--config", str(tmp_path / "study.yaml"), "--prepare-only"]) == 0
    said = capsys.readouterr().out
    assert f"priors {st.prior_url}" in said and "is complete for this teacher" in said  # nothing rewritten

    # --rows: only the named rows train now (full's missing file stays missing, nothing trains),
    # the report reads what is there; a row the study lacks is refused before anything starts.
    path.unlink()
    partial = study_mod.run_study(cfg, only_rows=["baseline"])
    assert not path.exists() and [r["method"] for r in partial["table1"]][:1] == ["Monodepth2 (night-only)"]
    assert "0 row x seeds to run" in capsys.readouterr().out
    assert main(["study", "--config", str(tmp_path / "study.yaml"), "--rows", "baseline,nope"]) == 2
    assert "--rows names rows that are not in study t: nope (rows: baseline, full)" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # an empty list would train every row
        main(["study", "--config", str(tmp_path / "study.yaml"), "--rows", ","])
    assert "--rows: names no row: ','" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # --report-only trains nothing, so --rows beside it is refused
        main(["study", "--config", str(tmp_path / "study.yaml"), "--report-only", "--rows", "baseline"])
    assert "argument --rows: not allowed with argument --report-only" in capsys.readouterr().err


def test_study_config_errors_name_the_field(tmp_path):
    from pipeline.config import ConfigError
    from pipeline.study.config import Study, StudyConfig, load_study_config

    bad = tmp_path / "s.yaml"
    bad.write_text("name: x\nrows: [{name: a, overides: {}}]\n")
    with pytest.raises(ConfigError, match="rows.0.overides"):
        load_study_config(bad)
    cfg = StudyConfig.model_validate({"rows": [{"name": "a", "overrides": {"method": {"loss": {"nope": 1}}}}]})
    with pytest.raises(ConfigError, match="method.loss.nope"):
        Study(cfg).job(cfg.rows[0], 0)
    with pytest.raises(ValueError, match="baseline_row 'nope' is not a row"):
        StudyConfig.model_validate({"rows": [{"name": "a"}], "baseline_row": "nope"})


def test_shipped_study_yamls_validate():
    from pathlib import Path

    from pipeline.study.config import Study, load_study_config
    from pipeline.study.run import submit_commands

    root = Path(__file__).resolve().parents[2] / "benchmarks" / "studies"
    for name in ("small", "table2", "paper", "search_verify"):
        cfg, d = load_study_config(root / f"{name}.yaml")
        st = Study(cfg, d)
        for row in cfg.rows:
            if row.kind == "train":
                st.job(row, cfg.seeds[0])
    cfg, d = load_study_config(root / "small.yaml")
    assert Study(cfg, d).baseline_row() == "night_baseline"  # the first night-only row, not the control
    assert Study(cfg, d).size() == (64, 160) and Study(cfg, d).steps() == 300
    assert sorted(r.table3 for r in cfg.rows if r.table3) == list(range(1, 9))  # Table III whole, in small.yaml
    cfg, d = load_study_config(root / "table2.yaml")
    st = Study(cfg, d)
    assert sorted(st.job(r, 0).method.discriminator.num_frames for r in cfg.rows) == [1, 2, 3, 5]
    # Only T changes: every row's L_self warps from the same two sources.
    assert {tuple(st.job(r, 0).method.source_frame_ids()) for r in cfg.rows} == {(-1, 1)}
    cfg, d = load_study_config(root / "small.yaml")
    st = Study(cfg, d)
    assert st.seeds_for(st.row("p8_full")) == [0, 1, 2, 3, 4] and st.seeds_for(st.row("p3_stlm_only")) == [0, 1, 2]
    kinds = {r.table3: (st.job(r, 0).stage, st.job(r, 0).method.discriminator.kind) for r in cfg.rows if r.table3}
    assert kinds[1] == kinds[2] == ("dasp", "patch") and all(kinds[i] == ("dasp", "splb") for i in range(3, 9))
    assert any(st.job(r, 0).stage == "night_baseline" for r in cfg.rows)  # no-discriminator row kept
    cfg, d = load_study_config(root / "paper.yaml")
    st = Study(cfg, d)
    assert (st.size(), st.steps(), cfg.runner.kind) == ((320, 576), None, "submit")
    job = st.job(cfg.rows[-2], 0)
    assert job.method.optim.batch_size == 8 and job.method.optim.epochs == 50 and job.train.max_steps is None
    cmds = submit_commands(st, cfg.rows[-2], 0, "jobs/x.yaml")
    assert cmds[0][:3] == ["dasp", "submit", "train"] and "--follow" in cmds[0]
    assert cmds[1][:3] == ["dasp", "submit", "eval"] and "--checkpoint" in cmds[1]

"""Which finished study rows a re-run may reuse: the fingerprint of a row x seed."""

from pathlib import Path

from pipeline.shards.schema import Manifest
from pipeline.study.config import Study, StudyConfig


def _study(output: Path) -> Study:
    return Study(StudyConfig.model_validate({
        "name": "t", "seeds": [0],
        "base_overrides": {"method": {"model": {"height": 64, "width": 96}},
                           "train": {"max_steps": 4, "eval_every": 2, "checkpoint_every": 4, "log_every": 2}},
        "output": str(output),
        "rows": [
            {"name": "teacher", "kind": "teacher"},
            {"name": "baseline", "overrides": {"stage": "night_baseline"}},
            {"name": "full", "overrides": {"stage": "dasp"}},
        ],
    }))


def _priors(study: Study, teacher_sha256: str) -> None:
    folder = Path(study.prior_url)
    folder.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(kind="priors", shards=[], config={"teacher_sha256": teacher_sha256}, created="now")
    (folder / "manifest.json").write_text(manifest.model_dump_json())


def _teacher(study: Study, weights: bytes) -> None:
    """A stand-in checkpoint whose depth net is ``weights`` (the teacher hash reads the net)."""
    import torch

    from pipeline.checkpoint import FORMAT

    Path(study.teacher_ckpt).parent.mkdir(parents=True, exist_ok=True)
    net = {"w": torch.frombuffer(bytearray(weights), dtype=torch.uint8)}
    torch.save({"format": FORMAT, "depth_net": net}, study.teacher_ckpt)


def test_a_retrained_teacher_redoes_the_rows_it_feeds_and_a_moved_study_keeps_its_own(tmp_path):
    a, b = _study(tmp_path / "a"), _study(tmp_path / "b")
    for study in (a, b):
        _priors(study, "1" * 64)
        _teacher(study, b"weights")
    prints = {id(s): {r.name: s.fingerprint(r, 0) for r in s.cfg.rows} for s in (a, b)}
    assert prints[id(a)] == prints[id(b)]  # the same study in another folder
    assert len(set(prints[id(a)].values())) == 3
    _priors(a, "2" * 64)  # priors of another teacher: the rows that read them
    changed = {r.name for r in a.cfg.rows if a.fingerprint(r, 0) != prints[id(a)][r.name]}
    assert changed == {"full"}
    _teacher(a, b"other weights")  # the teacher itself re-trained
    changed = {r.name for r in a.cfg.rows if a.fingerprint(r, 0) != prints[id(a)][r.name]}
    assert changed == {"teacher", "full"}


def test_what_a_run_prints_or_keeps_is_not_its_identity_and_what_it_learns_is(tmp_path):
    def baseline_print(train: dict) -> str:
        study = _study(tmp_path)
        study.cfg.rows[1].overrides["train"] = train
        return study.fingerprint(study.cfg.rows[1], 0)

    plain = baseline_print({})
    assert baseline_print({"keep_best": False}) == plain  # no best/checkpoint.pt: the same training
    assert baseline_print({"ray_log_level": "INFO"}) == plain
    assert baseline_print({"max_steps": 6}) != plain


def test_the_small_studies_keep_their_committed_rows_whatever_demo_yaml_becomes(tmp_path):
    """The small studies read the frozen recipe (benchmarks/studies/recipe_small.yaml), not the
    demo's: their rows without priors still match the committed 2026-12-22 row files, and a
    changed demo.yaml moves no row of any of them."""
    import json
    import re
    import shutil

    from pipeline.study.config import load_study_config
    from tests.conftest import REPO_ROOT

    committed = Path(REPO_ROOT, "benchmarks/results/study_logs/small_rows_2026-12-22")
    cfg, folder = load_study_config(Path(REPO_ROOT, "benchmarks/studies/small.yaml"))
    study = Study(cfg, folder)
    checked = 0
    for row in cfg.rows:
        if row.kind == "teacher" or study.job(row, 0).stage == "dasp" or not (committed / row.name).is_dir():
            continue  # a dasp row's fingerprint also holds the priors' teacher hash (no data here)
        for seed in study.seeds_for(row):
            if not (committed / row.name / f"seed{seed}.json").exists():
                continue  # a seed added since (the 5-seed rows)
            stored = json.loads((committed / row.name / f"seed{seed}.json").read_text())["fingerprint"]
            assert study.fingerprint(row, seed) == stored, (row.name, seed)
            checked += 1
    assert checked == 6  # night_baseline and ctl_baseline_all_frames, 3 seeds each

    # Every small study, from a copy of the configs whose demo.yaml is changed: every job equal.
    shutil.copytree(Path(REPO_ROOT, "benchmarks/studies"), tmp_path / "benchmarks/studies")
    shutil.copytree(Path(REPO_ROOT, "jobs/configs"), tmp_path / "jobs/configs")
    demo = tmp_path / "jobs/configs/demo.yaml"
    changed = re.sub(r"weight_g: [0-9.]+", "weight_g: 0.5", demo.read_text()).replace("seed: 0", "seed: 7")
    assert changed.count("weight_g: 0.5") == 1 and "seed: 7" in changed  # the change is real
    demo.write_text(changed)
    for path in sorted(Path(REPO_ROOT, "benchmarks/studies").glob("small*.yaml")):
        jobs = []
        for root in (Path(REPO_ROOT), tmp_path):
            c, f = load_study_config(root / "benchmarks/studies" / path.name)
            s = Study(c, f)
            jobs.append([s.job(r, seed).model_dump(mode="json") for r in c.rows if r.kind != "teacher"
                         for seed in s.seeds_for(r)])
        assert jobs[0] == jobs[1], path.name


def test_init_from_teacher_starts_the_nets_from_the_studys_teacher_and_its_hash_is_in_the_fingerprint(
        tmp_path, random_teacher):
    import shutil

    import pytest
    import torch

    from dasp.config import MethodConfig
    from dasp.step import build_models
    from dasp.torch_file import CheckpointError
    from pipeline import checkpoint as ckpt_io

    study = Study(StudyConfig.model_validate({
        "name": "t", "seeds": [0, 1], "output": str(tmp_path / "s"),
        "base_overrides": {"method": {"model": {"height": 64, "width": 96}}},
        "rows": [{"name": "init", "seeds": [0, 1, 2], "overrides": {
            "stage": "night_baseline", "method": {"model": {"init_from": "teacher"}}}},
                 {"name": "plain", "overrides": {"stage": "night_baseline"}}]}))
    init, plain = study.cfg.rows
    assert study.job(init, 0).method.model.init_from == study.teacher_ckpt
    assert study.seeds_for(init) == [0, 1, 2] and study.seeds_for(plain) == [0, 1] and study.all_seeds() == [0, 1, 2]
    before = study.fingerprint(init, 0)
    Path(study.teacher_ckpt).parent.mkdir(parents=True)
    shutil.copy(random_teacher, study.teacher_ckpt)
    assert study.fingerprint(init, 0) != before  # the teacher's weights are part of the row
    assert study.fingerprint(plain, 0) == study.fingerprint(plain, 0)

    method = MethodConfig.model_validate({"model": {"height": 64, "width": 96}})
    torch.manual_seed(123)
    depth_net, pose_net, _ = build_models(method, with_discriminator=False)
    ckpt_io.load_nets(study.teacher_ckpt, depth_net, pose_net)
    state = ckpt_io.load(random_teacher)
    for net, key in ((depth_net, "depth_net"), (pose_net, "pose_net")):
        for name, value in net.state_dict().items():
            assert torch.equal(value, state[key][name]), (key, name)
    bad = tmp_path / "bad.pt"
    torch.save({**state, "depth_net": {"no": torch.zeros(1)}}, bad)
    with pytest.raises(CheckpointError, match="init_from .*bad.pt: its nets do not fit"):
        ckpt_io.load_nets(str(bad), depth_net, pose_net)


def test_make_demos_dasp_is_the_studys_full_model():
    """One DASP recipe: the method tree `make demo` trains for its DASP row is the small study's
    #8 (full DASP) row's, but for the budget (the global batch: 8 on 2 DDP workers against 4 in
    one process). Issue: the row called DASP in the demo is the study's full model."""
    from pipeline.config import load_job_config
    from pipeline.study.config import load_study_config
    from tests.conftest import REPO_ROOT

    cfg, folder = load_study_config(Path(REPO_ROOT, "benchmarks/studies/small.yaml"))
    study = Study(cfg, folder)
    (full,) = [r for r in cfg.rows if r.name == "p8_full"]
    study_method = study.job(full, 0).method.model_dump(mode="json")
    demo_method = load_job_config(Path(REPO_ROOT, "jobs/configs/demo.yaml")).method.model_dump(mode="json")
    assert (demo_method["optim"].pop("batch_size"), study_method["optim"].pop("batch_size")) == (8, 4)
    differing = {f"{section}.{key}": (demo_method[section].get(key), study_method[section].get(key))
                 for section in study_method for key in set(study_method[section]) | set(demo_method[section])
                 if demo_method[section].get(key) != study_method[section].get(key)}
    assert differing == {}

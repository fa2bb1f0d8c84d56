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
    Path(study.teacher_ckpt).parent.mkdir(parents=True, exist_ok=True)
    Path(study.teacher_ckpt).write_bytes(weights)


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

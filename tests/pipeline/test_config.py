"""The job config tree loads without the heavy half of the stack (torch, webdataset, PIL):
`dasp submit` and editors validate configs without paying for it."""

import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO_ROOT


def test_loading_a_job_config_imports_no_torch():
    code = ("import sys; from pipeline.config import load_job_config; "
            "load_job_config('jobs/configs/robotcar_night.yaml', ['method.optim.batch_size=4']); "
            "print(sorted(m for m in ('torch', 'webdataset', 'PIL') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "[]"


def test_dasp_help_imports_no_torch_ray_or_mlflow():
    """`dasp --help` and every command's parser stay quick: the heavy stack loads when a command runs."""
    code = ("import sys; from pipeline.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('torch', 'ray', 'mlflow', 'webdataset') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "[]"


def test_shards_package_names_resolve_lazily():
    import pipeline.shards as shards

    assert {name: getattr(shards, name).__module__.rsplit(".", 1)[-1] for name in
            ("ReaderConfig", "ShardWriter", "read_manifest", "Manifest")} == {
        "ReaderConfig": "reader_config", "ShardWriter": "writer", "read_manifest": "manifest", "Manifest": "schema"}
    assert all(getattr(shards, name) is not None for name in shards.__all__)  # every public name resolves


def test_derive_job_layers_in_order_and_names_the_source_of_a_bad_field(tmp_path):
    from pipeline.config import ConfigError, derive_job

    base = tmp_path / "base.yaml"
    base.write_text("name: base\nseed: 3\ntrain: {max_steps: 10, eval_every: 5}\n")
    job = derive_job(str(base), {"train": {"max_steps": 20}}, {"name": "top", "train": {"eval_every": 4}},
                     where="test")
    assert (job.name, job.seed, job.train.max_steps, job.train.eval_every) == ("top", 3, 20, 4)
    assert derive_job({"seed": 1}, where="test").seed == 1 and derive_job(None, where="test").name == "dasp-demo"
    try:
        derive_job(str(base), {"train": {"max_steps": "many"}}, where="study s row r")
    except ConfigError as err:
        assert "study s row r" in str(err) and "train.max_steps" in str(err)
    else:
        raise AssertionError("an invalid field was accepted")


def test_a_relative_base_is_read_against_the_folder_of_the_file_naming_it(tmp_path):
    from pipeline.config import config_relative

    assert config_relative("../jobs/demo.yaml", tmp_path / "studies") == str((tmp_path / "jobs/demo.yaml").resolve())
    assert config_relative("/abs/demo.yaml", tmp_path) == "/abs/demo.yaml"
    assert config_relative("s3://b/demo.yaml", tmp_path) == "s3://b/demo.yaml"
    assert config_relative(None, tmp_path) is None


def test_study_and_search_resolve_base_the_same_way(tmp_path):
    """The shipped study and search name their base relative to themselves."""
    from pipeline.study.config import load_study_config
    from pipeline.tune.config import load_tune_config

    root = Path(REPO_ROOT)
    study, _ = load_study_config(root / "benchmarks/studies/small.yaml")
    assert study.base == str(root / "benchmarks/studies/recipe_small.yaml")  # the frozen recipe
    assert load_tune_config(root / "jobs/configs/tune.yaml").base == str(root / "jobs/configs/demo.yaml")


def test_commented_defaults_of_every_kind_load_back_to_the_defaults():
    """`dasp config defaults KIND` is valid YAML that validates to the model's defaults, and every
    field of the tree appears with its description."""
    import yaml

    from pipeline.cluster.kinds import KINDS
    from pipeline.config import commented_defaults

    for kind in KINDS.values():
        model = kind.model()
        text = commented_defaults(model)
        data = yaml.safe_load(text)
        required = {name: [{"name": "r", "kind": "teacher"}] for name, info in model.model_fields.items()
                    if info.is_required()}  # only the study's rows: a user must write them
        assert sorted(required) == (["rows"] if kind.name == "study" else []), kind.name
        assert text.count("# required") == len(required)
        assert model.model_validate({**data, **required}) == model(**required), kind.name
        for name, info in model.model_fields.items():
            assert f"\n{name}:" in "\n" + text, (kind.name, name)
            if info.description:
                assert info.description.split()[0] in text, (kind.name, name)


def test_config_commands_print_defaults_and_name_the_bad_field():
    run = lambda *a: subprocess.run([sys.executable, "-m", "pipeline.cli", "config", *a], cwd=REPO_ROOT,  # noqa: E731
                                    capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    out = run("defaults", "teacher")
    assert out.returncode == 0 and "# Ray Data actors holding the teacher.\nconcurrency: 2" in out.stdout
    ok = run("check", "train", "jobs/configs/demo.yaml")
    assert ok.returncode == 0 and "a valid train config" in ok.stdout
    bad = run("check", "train", "jobs/configs/demo.yaml", "train.max_steps=abc")
    assert bad.returncode == 2 and "train.max_steps" in bad.stderr and "jobs/configs/demo.yaml" in bad.stderr

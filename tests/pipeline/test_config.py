"""The job config tree loads without the heavy half of the stack (torch, webdataset, PIL):
`dasp submit` and editors validate configs without paying for it."""

import subprocess
import sys

from tests.conftest import REPO_ROOT


def test_loading_a_job_config_imports_no_torch():
    code = ("import sys; from pipeline.config import load_job_config; "
            "load_job_config('jobs/configs/robotcar_night.yaml', ['method.optim.batch_size=4']); "
            "print(sorted(m for m in ('torch', 'webdataset', 'PIL') if m in sys.modules))")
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

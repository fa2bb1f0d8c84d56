"""`dasp submit` / `dasp jobs` against a real local Ray head (Jobs API on loopback).

The head is started with `ray start --head` on free ports and a temp dir of its own; it is
stopped by signalling exactly the processes that belong to it (found by that temp dir and its
GCS port, plus their descendants), never with `ray stop`, which would kill every local Ray
instance, including other test sessions'.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from pipeline.cluster import submit as sub

REPO_ROOT = Path(__file__).resolve().parents[1]
TINY_DATA = {
    "height": 32,
    "width": 64,
    "num_train_day_sequences": 1,
    "num_train_night_sequences": 1,
    "num_val_sequences": 1,
    "num_test_sequences": 1,
    "frames_per_sequence": 4,
    "num_moving_cars": 1,
    "num_workers": 0,
}


def _free_ports(n: int) -> list[int]:
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def _processes() -> dict[int, tuple[int, str]]:
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        out[int(entry)] = (ppid, cmd)
    return out


def _head_processes(temp_dir: str, gcs_port: int) -> set[int]:
    """PIDs of this head: commands naming its temp dir or GCS port, and all their descendants."""
    procs = _processes()
    mine = {p for p, (_, cmd) in procs.items() if temp_dir in cmd or f":{gcs_port} " in cmd + " "
            or f":{gcs_port}," in cmd}
    grew = True
    while grew:
        grew = False
        for p, (ppid, _) in procs.items():
            if ppid in mine and p not in mine:
                mine.add(p)
                grew = True
    mine.discard(os.getpid())
    return mine


def _stop_head(temp_dir: str, gcs_port: int) -> None:
    for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 2.0)):
        pids = _head_processes(temp_dir, gcs_port)
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and _head_processes(temp_dir, gcs_port):
            time.sleep(0.2)


@pytest.fixture(scope="module")
def ray_head():
    """A real Ray head with the dashboard and Jobs API: yields its http:// address."""
    bin_dir = Path(sys.executable).parent
    ray_bin = bin_dir / "ray"
    if not ray_bin.exists():
        pytest.fail(f"no ray executable next to {sys.executable}")
    # Short: Ray puts unix sockets under it (108-byte limit).
    temp_dir = tempfile.mkdtemp(prefix="dr")
    gcs, dash, client_port, agent_port = _free_ports(4)
    env = dict(os.environ)
    # The job's `python` must be this venv's interpreter.
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    for var in ("RAY_ADDRESS", "RAY_API_SERVER_ADDRESS"):
        env.pop(var, None)
    cmd = [
        str(ray_bin), "start", "--head", f"--port={gcs}", "--node-ip-address=127.0.0.1",
        "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}", "--include-dashboard=true",
        f"--ray-client-server-port={client_port}", f"--dashboard-agent-listen-port={agent_port}",
        "--num-cpus=2", "--num-gpus=0", f"--temp-dir={temp_dir}", "--disable-usage-stats",
    ]
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
        if proc.returncode != 0:
            pytest.fail(f"ray start failed:\n{proc.stdout}\n{proc.stderr}")
        address = f"http://127.0.0.1:{dash}"
        client = sub.client(address)
        deadline = time.monotonic() + 120
        while True:
            try:
                client.list_jobs()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(1)
        yield address
    finally:
        _stop_head(temp_dir, gcs)
        leftover = _head_processes(temp_dir, gcs)
        shutil.rmtree(temp_dir, ignore_errors=True)
        assert not leftover, f"Ray head processes survived: {sorted(leftover)}"


def dasp(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """The real CLI, as a user runs it (exit code, stdout, stderr)."""
    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def dasp_in_process(capsys, *args: str) -> subprocess.CompletedProcess:
    """The CLI's `main` in this process, for the cases that end before any job starts: the
    same exit code and output as `dasp` without a 2 s interpreter start-up each
    (test_invalid_train_config_creates_no_job keeps the subprocess's exit code checked)."""
    from pipeline.cli import main

    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(["dasp", *args], code, out, err)


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "tiny_data.yaml"
    path.write_text(yaml.safe_dump(TINY_DATA))
    return path


def _job_ids(address: str) -> set[str]:
    return {j.submission_id for j in sub.client(address).list_jobs()}


# ------------------------------------------------------------------------- no cluster needed


# The fixture project's entry script for the `data` kind: prints every file of the job's
# working dir (what Ray uploaded) and the config it was given.
LISTING_SCRIPT = """\
import argparse, json, os
import yaml
parser = argparse.ArgumentParser()
parser.add_argument("--config")
args, _ = parser.parse_known_args()
files = sorted(os.path.relpath(os.path.join(d, f)).replace(os.sep, "/")
               for d, _, names in os.walk(".") for f in names)
with open(args.config) as f:
    config = yaml.safe_load(f)
print("DASP_LISTING " + json.dumps({"files": files, "config": config}))
"""

# path -> content; what each file is to git and to Ray's packaging is in PACKAGED below.
PROJECT_FILES = {
    ".gitignore": "*.log\n/scratch/\nmlruns/\n",
    "pyproject.toml": "[project]\nname = 'p'\n",
    "jobs/data.py": LISTING_SCRIPT,
    "jobs/configs/in_project.yaml": yaml.safe_dump(TINY_DATA),
    "pkg/mod.py": "x = 1\n",
    "pkg/__pycache__/mod.cpython-311.pyc": "",
    "benchmarks/results/r.json": "{}\n",
    "forced.log": "tracked although .gitignore ignores it\n",
    "notes.md": "untracked, not ignored\n",
    "sub/.gitignore": "*.tmp\n",
    "sub/keep.py": "",
    "sub/drop.tmp": "",
    "scratch/ignored.yaml": yaml.safe_dump(TINY_DATA),
    "out.log": "",
    "mlruns/0/meta.yaml": "",
    "venv/lib/site.py": "",
    ".env": "NOT_UPLOADED=1\n",
    "infra/mlflow/.env": "",
    "runs/r1/x.txt": "",
    "p.egg-info/PKG-INFO": "",
}
TRACKED = [".gitignore", "pyproject.toml", "jobs/data.py", "jobs/configs/in_project.yaml",
           "pkg/mod.py", "benchmarks/results/r.json", "forced.log"]
# What Ray uploads: tracked and untracked files, less what a .gitignore (the root's or a
# nested one) or DEFAULT_EXCLUDES ignores, tracked or not.
PACKAGED = [".gitignore", "jobs/configs/in_project.yaml", "jobs/data.py", "notes.md",
            "pkg/mod.py", "pyproject.toml", "sub/.gitignore", "sub/keep.py"]
# Those only a .gitignore ignores (mlruns/ is also in DEFAULT_EXCLUDES).
GITIGNORED = ["forced.log", "out.log", "scratch/ignored.yaml", "sub/drop.tmp"]


@pytest.fixture
def project(tmp_path, monkeypatch) -> Path:
    """A small git checkout with PROJECT_FILES (TRACKED added to the index), and git and Ray
    reading no ignore rules but its own."""
    if not shutil.which("git"):
        pytest.skip("git is not installed")
    monkeypatch.setenv("GIT_CONFIG_GLOBAL", os.devnull)
    monkeypatch.setenv("GIT_CONFIG_NOSYSTEM", "1")
    monkeypatch.delenv("RAY_RUNTIME_ENV_IGNORE_GITIGNORE", raising=False)
    root = tmp_path / "proj"
    for rel, text in PROJECT_FILES.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    subprocess.run(["git", "init", "-q", str(root)], check=True)
    subprocess.run(["git", "-C", str(root), "add", "-f", *TRACKED], check=True)
    return root


def _sparse(path: Path, size: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.truncate(size)


def test_package_files_are_git_files_less_gitignored_and_excluded(project, monkeypatch):
    assert sub.package_files(project) == PACKAGED
    # Ray's own switch to upload gitignored files: the estimate follows it, excludes still apply.
    monkeypatch.setenv("RAY_RUNTIME_ENV_IGNORE_GITIGNORE", "1")
    assert sub.package_files(project) == sorted(PACKAGED + GITIGNORED)
    shutil.rmtree(project / ".git")
    assert sub.package_files(project) is None  # not a checkout: Ray alone decides


def test_the_projects_own_package_holds_code_not_local_state():
    files = sub.package_files(REPO_ROOT)
    assert files is not None
    for needed in ("pipeline/cluster/submit.py", "jobs/data.py", "pyproject.toml", "jobs/configs/teacher.yaml"):
        assert needed in files
    for name in files:
        top = name.split("/")[0]
        assert top not in {".venv", ".git", "mlruns", "demo_runs", "mlflow.db", ".env"}, name
        assert "__pycache__" not in name and not name.endswith(".pyc"), name
        assert not name.startswith("benchmarks/results/"), name


def test_a_config_inside_the_project_is_used_in_place(tmp_path):
    config = REPO_ROOT / "jobs" / "configs" / "teacher.yaml"
    arc = sub.config_in_package(REPO_ROOT, config, sub.package_files(REPO_ROOT))
    assert arc == "jobs/configs/teacher.yaml"
    # The project itself is the working dir: nothing is staged.
    assert sub.stage_working_dir(REPO_ROOT, config, arc, tmp_path) == REPO_ROOT
    assert list(tmp_path.iterdir()) == []


def test_a_config_outside_the_package_is_copied_into_a_mirror_of_the_project(project, tmp_path,
                                                                              tiny_config):
    files = sub.package_files(project)
    assert sub.config_in_package(project, project / "jobs/configs/in_project.yaml", files) == (
        "jobs/configs/in_project.yaml")
    # In the project but gitignored (or excluded): Ray would not upload it, so it is copied.
    assert sub.config_in_package(project, project / "scratch/ignored.yaml", files) == (
        ".dasp_submit/ignored.yaml")
    arc = sub.config_in_package(project, tiny_config, files)
    assert arc == ".dasp_submit/tiny_data.yaml"
    staging = tmp_path / "staging"
    staging.mkdir()
    assert sub.stage_working_dir(project, tiny_config, arc, staging) == staging
    mirrored = {p.name for p in staging.iterdir() if p.is_symlink()}
    assert mirrored == {p.name for p in project.iterdir()}
    assert all((staging / n).resolve() == (project / n).resolve() for n in mirrored)
    assert yaml.safe_load((staging / arc).read_text()) == TINY_DATA
    assert not (project / ".dasp_submit").exists()  # the checkout is never written to


def test_an_oversized_package_is_refused_before_any_cluster_is_reached(project, tiny_config):
    _sparse(project / "data/huge.bin", 90 * 2**20)
    _sparse(project / "data/more.bin", 20 * 2**20)
    _sparse(project / "venv/lib/libbig.so", 900 * 2**20)  # excluded: not counted
    _sparse(project / "scratch/big.bin", 900 * 2**20)  # gitignored: not counted
    with pytest.raises(sub.SubmitError) as err:
        sub.check_package_size(project, sub.package_files(project))
    assert "would be 110 MiB (the Jobs API takes 100 MiB)" in str(err.value)
    assert "largest files: data/huge.bin, data/more.bin, " in str(err.value)
    # Through submit: refused with no address given, so before any client exists.
    with pytest.raises(sub.SubmitError, match="would be 110 MiB"):
        sub.submit("data", None, tiny_config, root=project, entry_options={"--out": "s3://b/d"})


def test_a_large_package_warns(project):
    _sparse(project / "data/medium.bin", 30 * 2**20)
    assert sub.check_package_size(project, sub.package_files(project)) == [
        "uploading a 30 MiB working dir"]
    (project / "data/medium.bin").unlink()
    assert sub.check_package_size(project, sub.package_files(project)) == []


def test_entrypoint_runs_the_matching_job_script():
    ep = sub.build_entrypoint("data", ".dasp_submit/x.yaml", ["height=32", "tag=a b"],
                              ["--out", "s3://b/d"])
    assert ep == "python jobs/data.py --config .dasp_submit/x.yaml --out s3://b/d height=32 'tag=a b'"
    assert sub.build_entrypoint("day", "c.yaml", ["seed=1"], []) == "python jobs/train.py --config c.yaml stage=day seed=1"
    with pytest.raises(sub.SubmitError, match="unknown job kind .study."):
        sub.build_entrypoint("study", "c.yaml", [], [])


@pytest.mark.parametrize(
    "env, fragment",
    [
        ({"AWS_SECRET_ACCESS_KEY": "x"}, "looks like a credential"),
        ({"MLFLOW_TRACKING_PASSWORD": "x"}, "looks like a credential"),
        ({"AWS_SESSION_TOKEN": "x"}, "looks like a credential"),
        ({"SOME_OTHER_VAR": "x"}, "not allowed"),
        ({"MLFLOW_TRACKING_URI": "http://alice:hunter2@mlflow:5000"}, "password"),
    ],
)
def test_runtime_env_refuses_credentials(env, fragment):
    with pytest.raises(sub.SubmitError, match=fragment):
        sub.build_runtime_env("wd", env=env)


def test_runtime_env_carries_only_locations():
    env = {"MLFLOW_TRACKING_URI": "http://mlflow:5000", "AWS_ENDPOINT_URL": "http://minio:9000",
           "MLFLOW_S3_ENDPOINT_URL": "http://minio:9000"}
    rt = sub.build_runtime_env("wd", env=env, pip=["webdataset==1.0.2"])
    assert rt == {"working_dir": "wd", "excludes": list(sub.DEFAULT_EXCLUDES), "env_vars": env,
                  "pip": {"packages": ["webdataset==1.0.2"], "pip_check": False}}
    assert sub.build_runtime_env("wd", image="dasp:0.1.0")["image_uri"] == "dasp:0.1.0"
    with pytest.raises(sub.SubmitError):
        sub.build_runtime_env("wd", pip=["x"], image="dasp:0.1.0")


def test_mlflow_uri_flag_sets_the_jobs_tracking_uri_whatever_its_config_says(monkeypatch):
    from pipeline.config import load_job_config
    from pipeline.tune.config import load_tune_config

    uri = "http://mlflow.example:5000"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://from-the-variable:5000")
    cfg = os.path.join(REPO_ROOT, "jobs/configs")
    # demo.yaml sets no tracking URI: the variable's, unless the flag names one.
    assert load_job_config(f"{cfg}/demo.yaml").tracking.tracking_uri == "http://from-the-variable:5000"
    # robotcar_night.yaml sets one: the config wins over the variable, the flag over both.
    assert load_job_config(f"{cfg}/robotcar_night.yaml").tracking.tracking_uri == "http://mlflow.mlflow.svc:5000"
    for kind, path in [("train", "demo.yaml"), ("dasp", "robotcar_night.yaml")]:
        overrides = sub.with_tracking_uri(kind, f"{cfg}/{path}", ["train.max_steps=5"], uri)
        assert overrides == ["train.max_steps=5", f"tracking.tracking_uri={uri}"]
        assert load_job_config(f"{cfg}/{path}", overrides).tracking.tracking_uri == uri
    overrides = sub.with_tracking_uri("tune", f"{cfg}/tune.yaml", [], uri)
    assert overrides == [f"job.tracking.tracking_uri={uri}"]
    from pipeline.tune.config import base_job

    assert base_job(load_tune_config(f"{cfg}/tune.yaml", overrides)).tracking.tracking_uri == uri
    monkeypatch.delenv("MLFLOW_TRACKING_URI")
    assert load_job_config(f"{cfg}/demo.yaml").tracking.tracking_uri == "sqlite:///demo_runs/mlflow.db"


# ------------------------------------------------------------------------- on the Ray head


def _listing(address: str, job_id: str) -> dict:
    client = sub.client(address)
    status = sub.wait_for_status(client, job_id, sub.TERMINAL_STATUSES, poll_s=0.5, timeout_s=120)
    logs = client.get_job_logs(job_id)
    assert status == "SUCCEEDED", logs
    line = next(x for x in logs.splitlines() if x.startswith("DASP_LISTING "))
    return json.loads(line.split(" ", 1)[1])


@pytest.mark.parametrize("inside", [True, False])
def test_ray_uploads_what_git_lists_and_the_config(ray_head, project, tiny_config, inside):
    """Ray's packaging (working_dir + excludes, .gitignore files) against package_files:
    the same files, plus the config copied in when it is not in the package."""
    config = project / "jobs/configs/in_project.yaml" if inside else tiny_config
    res = sub.submit("data", ray_head, config, ["height=64"], root=project,
                     entry_options={"--out": "s3://b/d"})
    arc = "jobs/configs/in_project.yaml" if inside else ".dasp_submit/tiny_data.yaml"
    assert res.entrypoint == f"python jobs/data.py --config {arc} --out s3://b/d height=64"
    listing = _listing(ray_head, res.job_id)
    assert listing["files"] == sorted(PACKAGED + ([] if inside else [arc]))
    assert listing["config"] == TINY_DATA
    info = sub.client(ray_head).get_job_info(res.job_id)
    assert info.runtime_env["excludes"] == list(sub.DEFAULT_EXCLUDES)
    assert info.runtime_env["working_dir"].startswith("gcs://_ray_pkg_")


def test_ray_refuses_a_working_dir_over_100_mib_and_nothing_is_submitted(ray_head, project,
                                                                         tiny_config):
    """Where the size check cannot run (no git checkout), Ray's own refusal: the Jobs API
    takes 100 MiB (MAX_PACKAGE_BYTES), whatever its 512 MiB GCS limit says."""
    shutil.rmtree(project / ".git")
    _sparse(project / "data/huge.bin", sub.MAX_PACKAGE_BYTES + 2**20)
    before = _job_ids(ray_head)
    with pytest.raises(sub.SubmitError, match=r"Ray refused to upload the working dir .*413"):
        sub.submit("data", ray_head, tiny_config, root=project, entry_options={"--out": "s3://b/d"})
    assert _job_ids(ray_head) == before


def test_submit_data_follow_succeeds(ray_head, tiny_config, tmp_path):
    out = tmp_path / "synthetic"
    res = dasp("submit", "data", "--address", ray_head, "--config", str(tiny_config),
               "--out", str(out), "--follow", "frames_per_sequence=5")
    assert res.returncode == 0, res.stdout + res.stderr
    job_id = res.stdout.splitlines()[0].strip()
    assert job_id.startswith("dasp-data-")
    assert f"samples to {out}" in res.stdout  # the followed logs
    assert f"job {job_id} SUCCEEDED" in res.stderr

    manifest = json.loads((out / "manifest.json").read_text())
    per_split = {(s["split"], s["domain"]): s["num_samples"] for s in manifest["shards"]}
    # 5 frames, windows [-1, 0, 1]: 3 windows per sequence; one sequence per split/domain.
    assert per_split == {(split, domain): 3 for split in ("train", "val", "test") for domain in ("day", "night")}
    assert manifest["config"]["frames_per_sequence"] == 5  # the override reached the job

    status = dasp("jobs", "status", job_id, "--address", ray_head)
    assert status.returncode == 0 and status.stdout.strip() == "SUCCEEDED"
    logs = dasp("jobs", "logs", job_id, "--address", ray_head)
    assert logs.returncode == 0 and f"generating synthetic dataset at {out}" in logs.stdout
    listing = dasp("jobs", "list", "--address", ray_head)
    row = next(line for line in listing.stdout.splitlines() if line.startswith(job_id))
    assert "SUCCEEDED" in row and " data " in row and "jobs/data.py" in row
    info = sub.client(ray_head).get_job_info(job_id)
    assert info.entrypoint.startswith("python jobs/data.py --config .dasp_submit/tiny_data.yaml")
    assert "env_vars" not in (info.runtime_env or {})
    assert info.runtime_env["excludes"] == list(sub.DEFAULT_EXCLUDES)


def test_jobs_stop_stops_a_running_job(ray_head, tiny_config, tmp_path):
    out = tmp_path / "big"
    res = dasp("submit", "data", "--address", ray_head, "--config", str(tiny_config),
               "--out", str(out), "height=192", "width=640", "frames_per_sequence=2000",
               "num_train_day_sequences=4")
    assert res.returncode == 0, res.stderr
    job_id = res.stdout.strip()
    client = sub.client(ray_head)
    deadline = time.monotonic() + 120
    while "generating synthetic dataset" not in client.get_job_logs(job_id):
        assert sub.status_name(client.get_job_status(job_id)) in ("PENDING", "RUNNING")
        assert time.monotonic() < deadline, "the job never started"
        time.sleep(1)
    assert sub.status_name(client.get_job_status(job_id)) == "RUNNING"

    stop = dasp("jobs", "stop", job_id, "--address", ray_head)
    assert stop.returncode == 0, stop.stderr
    assert stop.stdout.strip() == "STOPPED"
    assert sub.status_name(client.get_job_status(job_id)) == "STOPPED"
    assert not (out / "manifest.json").exists()  # the manifest is the commit: never written
    again = dasp("jobs", "stop", job_id, "--address", ray_head)
    assert again.returncode == 0 and "was not running" in again.stderr


def test_follow_exits_nonzero_when_the_job_fails(ray_head, tiny_config, tmp_path):
    """A valid config whose job fails on the cluster: the output dataset already exists."""
    from pipeline.sources.synthetic import SyntheticConfig, generate_dataset

    out = tmp_path / "exists"
    generate_dataset(SyntheticConfig(**TINY_DATA), str(out), progress=False)
    before = (out / "manifest.json").read_bytes()
    res = dasp("submit", "data", "--address", ray_head, "--config", str(tiny_config),
               "--out", str(out), "--follow")
    assert res.returncode == 1, res.stdout + res.stderr
    job_id = res.stdout.splitlines()[0].strip()
    assert f"job {job_id} FAILED" in res.stderr
    assert (out / "manifest.json").read_bytes() == before  # nothing written over


def test_jobs_commands_on_an_unknown_job(ray_head, capsys):
    for action in ("status", "logs", "stop"):
        res = dasp_in_process(capsys, "jobs", action, "no-such-job", "--address", ray_head)
        assert res.returncode == 1 and "no-such-job" in res.stderr, (action, res.stderr)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["heigth=32"], "heigth"),  # a typo in a key
        (["height=8"], "height"),  # a value out of range
        (["frame_ids=[1,0]"], "frame_ids"),
        (["--env", "AWS_SECRET_ACCESS_KEY=abc"], "credential"),
        (["--mlflow-uri", "http://bob:pw@mlflow:5000"], "password"),
    ],
)
def test_invalid_submission_creates_no_job(ray_head, tiny_config, tmp_path, capsys, args, fragment):
    before = _job_ids(ray_head)
    res = dasp_in_process(capsys, "submit", "data", "--address", ray_head, "--config", str(tiny_config),
                          "--out", str(tmp_path / "never"), *args)
    assert res.returncode == 2
    assert fragment in res.stderr and "nothing was submitted" in res.stderr
    assert res.stdout == ""
    assert _job_ids(ray_head) == before
    assert not (tmp_path / "never").exists()


def test_invalid_train_config_creates_no_job(ray_head, tmp_path):
    cfg = tmp_path / "train.yaml"
    cfg.write_text(yaml.safe_dump({"name": "x", "train": {"num_workers": -1}}))
    before = _job_ids(ray_head)
    res = dasp("submit", "train", "--address", ray_head, "--config", str(cfg))
    assert res.returncode == 2 and "train.num_workers" in res.stderr
    res = dasp("submit", "train", "--address", ray_head, "--config", str(tmp_path / "missing.yaml"))
    assert res.returncode == 2 and "not found" in res.stderr
    assert _job_ids(ray_head) == before


@pytest.mark.slow
def test_submit_train_follow_succeeds_and_logs_to_mlflow(ray_head, tmp_path):
    """A tiny synthetic training (Ray Train, one worker) submitted as a job, to the end."""
    from pipeline.sources.synthetic import SyntheticConfig, generate_dataset

    data = tmp_path / "windows"
    generate_dataset(SyntheticConfig(**{**TINY_DATA, "height": 64, "width": 96,
                                        "frames_per_sequence": 6}), str(data), progress=False)
    db = tmp_path / "mlflow.db"
    cfg = tmp_path / "train_tiny.yaml"
    cfg.write_text(yaml.safe_dump({
        "name": "submit-train",
        "stage": "day",
        "method": {"model": {"height": 64, "width": 96}, "optim": {"batch_size": 2}},
        "data": {"windows_url": str(data), "loader_workers": 0},
        "train": {"num_workers": 1, "max_steps": 2, "checkpoint_every": 2, "eval_every": 2,
                  "log_every": 1, "storage_path": str(tmp_path / "ray")},
        "eval": {"max_val_samples": 2, "num_pictures": 0},
        "tracking": {"tracking_uri": f"sqlite:///{db}", "experiment": "submit-test",
                     "log_model": False},
    }))
    res = dasp("submit", "train", "--address", ray_head, "--config", str(cfg), "--follow",
               "seed=3", timeout=900)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    job_id = res.stdout.splitlines()[0].strip()
    assert job_id.startswith("dasp-train-") and f"job {job_id} SUCCEEDED" in res.stderr
    assert "[day] submit-train" in res.stdout  # the followed logs of pipeline.train.driver

    import mlflow

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")
    exp = client.get_experiment_by_name("submit-test")
    runs = client.search_runs([exp.experiment_id])
    assert [r.info.run_name for r in runs] == ["submit-train"]
    run = runs[0]
    assert run.info.status == "FINISHED"
    assert run.data.params["seed"] == "3"  # the override reached the job
    assert run.data.tags["stage"] == "day"

"""The teacher job on Ray Data: one prior per window, values, hashes, resumability, safety."""

import io
import os
from datetime import datetime

import numpy as np
import pytest
import torch

from benchmarks.common import proc_stat
from pipeline import storage
from pipeline.checkpoint import depth_model_sha256
from pipeline.shards import ReaderConfig, decode_window, iter_tar_samples, read_manifest
from pipeline.teacher.config import TeacherConfig
from pipeline.teacher.job import load_teacher, run_teacher
from tests.pipeline.conftest import s3_dataset, tiny_synthetic_config

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def day_windows(s3_server):
    # Three day shards, so that the 2 actors share work and one shard can be deleted.
    return s3_dataset(s3_server, "teacher-tests", tiny_synthetic_config(
        num_train_night_sequences=0, num_val_sequences=0, num_test_sequences=0, num_train_day_sequences=3,
        max_samples_per_shard=8))


def _mtimes(s3_server, prefix):
    objs = s3_server.client().list_objects_v2(Bucket="teacher-tests", Prefix=prefix)["Contents"]
    return {o["Key"]: o["LastModified"] for o in objs if o["Key"].endswith(".tar")}


def test_priors_match_direct_prediction_and_rerun_rewrites_only_missing(day_windows, random_teacher, ray_local,
                                                                       s3_server, mlflow_store):
    out = "s3://teacher-tests/priors"
    cfg = TeacherConfig(windows_url=day_windows, checkpoint=random_teacher, out_url=out, concurrency=2,
                        batch_size=6, tracking={"tracking_uri": mlflow_store})
    summary = run_teacher(cfg)
    source = read_manifest(day_windows)
    priors = read_manifest(out)
    day_shards = source.select("train", "day")
    assert [s.name for s in priors.shards] == [s.name for s in day_shards]
    assert [s.num_samples for s in priors.shards] == [s.num_samples for s in day_shards]
    assert priors.config["teacher_sha256"] == depth_model_sha256(random_teacher) == summary["teacher_sha256"]
    assert len(priors.config["source_manifest_sha256"]) == 64
    assert summary["shards_written"] == len(day_shards)

    # Values equal a direct DepthPredictor call on the same frames (float16 storage: 1e-3 relative).
    predictor = load_teacher(random_teacher, device="cpu")
    first = day_shards[0].name
    windows = {r["__key__"]: decode_window(r, ReaderConfig()) for r in iter_tar_samples(storage.join(day_windows, first))}
    keys = []
    for raw in iter_tar_samples(storage.join(out, first)):
        prior = np.load(io.BytesIO(raw["prior.npy"]))
        assert prior.dtype == np.float16 and prior.shape == (3, 64, 96)
        window = windows[raw["__key__"]]
        expected = predictor(window["frames"])[0][:, 0].numpy()
        np.testing.assert_allclose(prior.astype(np.float32), expected, rtol=2e-3, atol=1e-3)
        keys.append(raw["__key__"])
    assert sorted(keys) == sorted(windows)

    # MLflow run of its own, with the contact sheet.
    import mlflow

    client = mlflow.MlflowClient(mlflow_store)
    exp = client.get_experiment_by_name("dasp")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.stage = 'teacher'")
    assert runs and runs[0].data.metrics["teacher/frames"] == sum(s.num_samples for s in day_shards) * 3
    assert [a.path for a in client.list_artifacts(runs[0].info.run_id, "priors")]

    # Delete one output shard (and the manifest, as a crash would leave it): only it is redone.
    before = _mtimes(s3_server, "priors/")
    victim = day_shards[1].name
    s3_server.client().delete_object(Bucket="teacher-tests", Key=f"priors/{victim}")
    s3_server.client().delete_object(Bucket="teacher-tests", Key="priors/manifest.json")
    again = run_teacher(cfg.model_copy(update={"tracking": cfg.tracking.model_copy(update={"enabled": False})}))
    assert again["shards_written"] == 1 and again["shards_skipped"] == len(day_shards) - 1
    after = _mtimes(s3_server, "priors/")
    for key, mtime in before.items():
        if key.endswith(victim):
            assert key in after
        else:
            assert after[key] == mtime, f"{key} was rewritten"
    assert read_manifest(out).model_dump()["shards"] == priors.model_dump()["shards"]
    # Complete now: a third run does nothing, and says so in a summary of the same fields.
    done = run_teacher(cfg.model_copy(update={"tracking": cfg.tracking.model_copy(update={"enabled": False})}))
    assert done["shards_written"] == 0 and done["startup_s"] == 0.0 and set(done) == set(again)


def test_wrong_architecture_checkpoint_fails_before_writing(day_windows, tmp_path):
    from dasp.nets.depth_net import DepthNet

    net = DepthNet.create(50)  # a ResNet-50 teacher where the config says ResNet-18
    state = {"format": "dasp-checkpoint-v1", "method_config": {"model": {"height": 64, "width": 96}},
             "depth_net": net.state_dict()}
    bad = tmp_path / "bad.pt"
    torch.save(state, bad)
    out = tmp_path / "priors"
    with pytest.raises(ValueError, match=r"missing keys|unexpected keys|wrong shapes"):
        run_teacher(TeacherConfig(windows_url=day_windows, checkpoint=str(bad), out_url=str(out),
                                  tracking={"enabled": False}))
    assert not os.path.exists(out)


def orphaned_ray_workers() -> set[int]:
    """Pids of Ray worker processes whose parent is gone (init adopted them). Ray Data's actors
    outlive a SIGKILLed driver and its raylet, burning CPU, so the test reaps those it caused."""
    pids = set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read()
            ppid = int(proc_stat(int(entry))[1])
        except OSError:  # the process ended meanwhile
            continue
        if cmd.startswith(b"ray::") and ppid == 1:
            pids.add(int(entry))
    return pids


@pytest.mark.parametrize("executor", ["local", pytest.param("ray", marks=pytest.mark.ray)])
def test_killed_teacher_job_rerun_writes_only_the_missing_shards(random_teacher, tmp_path, executor):
    """`dasp teacher` SIGKILLed once its first prior shard is complete, on either executor
    (Ray Data, the default, and the per-shard loop): no manifest is left, and a re-run keeps
    every complete shard (same bytes, same mtime), writes the rest with every source sample,
    and only then the manifest."""
    import signal
    import subprocess
    import sys
    import time

    from pipeline.sources.synthetic import generate_dataset

    windows = tmp_path / "windows"
    generate_dataset(tiny_synthetic_config(num_train_night_sequences=0, num_val_sequences=0, num_test_sequences=0,
                                           num_train_day_sequences=3, max_samples_per_shard=1), str(windows),
                     progress=False)
    day = read_manifest(str(windows)).select("train", "day")
    assert len(day) >= 8
    out = tmp_path / "priors"
    argv = [sys.executable, "-m", "pipeline.cli", "teacher", "--windows", str(windows), "--checkpoint",
            random_teacher, "--out", str(out), f"executor={executor}", "batch_size=3", "tracking.enabled=false"]
    # Its own process group, killed whole as a lost node is: Ray Data's actors die with it.
    ray_workers_before = orphaned_ray_workers()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None and not list(out.glob("*.tar.info.json")):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    orphans = orphaned_ray_workers() - ray_workers_before  # Ray puts its workers in sessions of their own
    for pid in orphans:
        os.kill(pid, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    assert not (out / "manifest.json").exists()  # a killed job never looks complete
    complete = {p.name.removesuffix(".info.json") for p in out.glob("*.tar.info.json")}
    kept = {name: (out / name).stat().st_mtime_ns for name in complete}
    assert 1 <= len(complete) < len(day)
    # A shard no source shard maps to (an earlier run over another source) is an orphan.
    (out / "train-day-000999.tar").write_bytes(b"stale")
    (out / "train-day-000999.tar.info.json").write_text("{}")

    again = run_teacher(TeacherConfig(windows_url=str(windows), checkpoint=random_teacher, out_url=str(out),
                                      executor=executor, batch_size=3, tracking={"enabled": False}))
    assert again["shards_skipped"] == len(complete) and again["shards_written"] == len(day) - len(complete)
    assert {name: (out / name).stat().st_mtime_ns for name in complete} == kept
    priors = read_manifest(str(out))
    assert [s.name for s in priors.shards] == [s.name for s in day]
    assert [s.num_samples for s in priors.shards] == [s.num_samples for s in day]
    assert [sum(1 for _ in iter_tar_samples(storage.join(str(out), s.name))) for s in priors.shards] \
        == [s.num_samples for s in day]  # the tars themselves, not only the manifest
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name]  # no half-written file left
    assert not list(out.glob("train-day-000999*"))  # the commit removed the orphan and its sidecar
    assert datetime.fromisoformat(priors.created).tzinfo is not None  # the one `created` format


def test_the_teacher_hash_is_its_depth_net_not_its_file(random_teacher, tmp_path):
    """The same weights in another file (another run id, no optimiser) hash the same; one
    changed weight does not. So a regenerated study whose teacher trained bit for bit keeps
    its rows' fingerprints."""
    state = torch.load(random_teacher, weights_only=True)
    same = dict(state, extra={"mlflow_run_id": "another-run"}, opt_g=None)
    torch.save(same, tmp_path / "same.pt")
    changed = dict(state, depth_net={**state["depth_net"]})
    name = next(k for k, v in changed["depth_net"].items() if v.is_floating_point())
    changed["depth_net"][name] = changed["depth_net"][name].clone()
    changed["depth_net"][name].view(-1)[0] += 1e-3
    torch.save(changed, tmp_path / "changed.pt")
    assert (tmp_path / "same.pt").read_bytes() != open(random_teacher, "rb").read()
    assert depth_model_sha256(str(tmp_path / "same.pt")) == depth_model_sha256(random_teacher)
    assert depth_model_sha256(str(tmp_path / "changed.pt")) != depth_model_sha256(random_teacher)

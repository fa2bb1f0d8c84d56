"""Shards on real S3 (moto's server over HTTP) and local disk: writer, manifest, the
training and evaluation readers, and every bad-input case of the data contract."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile
from datetime import datetime

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline import storage
from pipeline.shards import (
    DatasetError,
    Manifest,
    ManifestNotFound,
    ReaderConfig,
    ShardError,
    ShardWriter,
    SkipLimitExceeded,
    StreamShape,
    eval_loader,
    iter_samples,
    prior_train_loader,
    read_manifest,
    train_loader,
    verify_dataset,
    write_manifest,
    write_shard,
)

H, W = 16, 24
FRAME_IDS = [-1, 0, 1]


def _png(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()


def make_window(i: int, split: str = "train", domain: str = "night", rng=None, depth: bool = True,
                size=(H, W), frame_ids=FRAME_IDS) -> tuple[dict, dict]:
    """A window sample dict and the arrays it was made from."""
    rng = rng or np.random.default_rng(i)
    seq = f"{domain}_{i // 10:04d}"
    frames = {f: rng.integers(0, 256, (*size, 3), dtype=np.uint8) for f in frame_ids}
    K = [[float(10 + i), 0.0, 12.5], [0.0, 11.0, 8.25], [0.0, 0.0, 1.0]]
    sample = {
        "__key__": f"syn/{seq}/{i:09d}",
        "json": {
            "schema_version": 1, "dataset": "syn", "split": split, "domain": domain,
            "sequence": seq, "frame_ids": list(frame_ids),
            "timestamps": [float(i + f) / 16 for f in frame_ids], "K": K, "image_size": list(size),
        },
    }
    for f, arr in frames.items():
        sample[f"frame{f}.png"] = _png(arr)
    d = None
    if depth:
        d = (rng.random(size, dtype=np.float32) * 80).astype(np.float32)
        d[0, 0] = 0.0
        sample["depth.npy"] = d
    return sample, {"frames": frames, "K": K, "depth": d}


def write_windows(url, n_train=23, n_test=7, per_shard=5, overwrite=False):
    originals = {}
    with ShardWriter(url, "windows", {"made_by": "test"}, max_samples_per_shard=per_shard,
                     overwrite=overwrite) as w:
        for i in range(n_train):
            s, o = make_window(i, "train", "night")
            w.write(s, "train", "night")
            originals[s["__key__"]] = (s, o)
        for i in range(1000, 1000 + n_test):
            s, o = make_window(i, "test", "night")
            w.write(s, "test", "night")
            originals[s["__key__"]] = (s, o)
    return originals


def check_decoded(batch, originals, index):
    key = batch["key"][index]
    _, o = originals[key]
    frames = batch["frames"][index]
    assert frames.dtype == torch.float32 and frames.shape == (len(FRAME_IDS), 3, H, W)
    for j, f in enumerate(FRAME_IDS):  # exact: uint8 -> /255 -> *255 round trip
        got = (frames[j] * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
        np.testing.assert_array_equal(got, o["frames"][f])
    assert torch.equal(batch["K"][index], torch.tensor(o["K"], dtype=torch.float32))
    assert torch.equal(batch["depth"][index, 0], torch.from_numpy(o["depth"]))


@pytest.fixture(params=["s3", "local"])
def dataset_root(request, tmp_path):
    if request.param == "s3":
        return request.getfixturevalue("s3_bucket") + "/ds"
    return str(tmp_path / "ds")


# ------------------------------------------------------------------ writer and manifest


def test_manifest_lists_shards_counts_and_hashes(dataset_root):
    write_windows(dataset_root)
    m = read_manifest(dataset_root)
    assert m.schema_version == 1 and m.kind == "windows" and m.config == {"made_by": "test"}
    names = [s.name for s in m.shards]
    assert names == [f"train-night-{i:06d}.tar" for i in range(5)] + [
        "test-night-000000.tar", "test-night-000001.tar"]
    assert [s.num_samples for s in m.shards] == [5, 5, 5, 5, 3, 5, 2]
    assert m.counts() == {("train", "night"): 23, ("test", "night"): 7}
    for s in m.shards:
        data = storage.read_bytes(storage.join(dataset_root, s.name))

        assert hashlib.sha256(data).hexdigest() == s.sha256 and len(data) == s.bytes
    assert verify_dataset(dataset_root) == []


def test_rerun_refuses_without_overwrite_and_overwrite_replaces(s3_bucket):
    url = s3_bucket + "/ds"
    write_windows(url, n_train=12, n_test=0, per_shard=3)  # 4 train shards
    with pytest.raises(FileExistsError, match="overwrite"):
        ShardWriter(url, "windows", {})
    assert read_manifest(url).num_samples == 12  # the refusal touched nothing
    w = ShardWriter(url, "windows", {"v": 2}, max_samples_per_shard=5, overwrite=True)
    # the old commit is gone before any new shard is written: no reader trusts the folder
    assert not storage.exists(storage.join(url, "manifest.json"))
    for i in range(6):
        w.write(make_window(i)[0], "train", "night")
    m = w.close()
    assert [s.name for s in m.shards] == ["train-night-000000.tar", "train-night-000001.tar"]
    assert read_manifest(url).config == {"v": 2}
    # shards of the old dataset that the new one does not list are removed
    left = sorted(storage.basename(u) for u in storage.list_urls(url))
    assert left == ["manifest.json", "train-night-000000.tar", "train-night-000001.tar"]
    assert verify_dataset(url) == []


def test_commit_removes_shards_of_a_killed_run_and_keeps_other_files(tmp_path):
    """No manifest, but shards of an interrupted writer and their sidecars: the commit removes
    every .tar it does not list (and files named after them); other files stay."""
    url = str(tmp_path / "ds")
    (tmp_path / "ds").mkdir()
    for name in ("train-night-000007.tar", "train-night-000007.tar.info.json", "README.txt"):
        (tmp_path / "ds" / name).write_bytes(b"x")
    write_windows(url, n_train=4, n_test=0, per_shard=4)
    m = read_manifest(url)
    assert sorted(p.name for p in (tmp_path / "ds").iterdir()) == [
        "README.txt", "manifest.json", *[s.name for s in m.shards]]
    assert datetime.fromisoformat(m.created).tzinfo is not None


def test_failed_writer_leaves_no_manifest_and_reader_refuses(s3_bucket, tmp_path):
    for url in (s3_bucket + "/broken", str(tmp_path / "broken")):
        with pytest.raises(RuntimeError, match="boom"):
            with ShardWriter(url, "windows", {}, max_samples_per_shard=4) as w:
                for i in range(6):
                    w.write(make_window(i)[0], "train", "night")
                raise RuntimeError("boom")
        assert not storage.exists(storage.join(url, "manifest.json"))
        # the shard that was open when it failed never appears (not even half of it)
        names = [storage.basename(u) for u in storage.list_urls(url)]
        assert names == ["train-night-000000.tar"], names
        with pytest.raises(ManifestNotFound, match=f"no manifest.json at {url}: the dataset is incomplete"):
            read_manifest(url)
        with pytest.raises(ManifestNotFound, match="no manifest.json"):
            train_loader(url, "train", "night", StreamShape(2, 2, num_workers=0))
        with pytest.raises(ManifestNotFound, match="no manifest.json"):
            eval_loader(url, "train", 0, 1, 2)


def test_writer_rejects_bad_samples_with_key():
    s, _ = make_window(3)
    s["json"]["schema_version"] = 7
    with pytest.raises(ShardError, match=r"syn/night_0000/000000003.*unknown schema version 7"):
        ShardWriter("memory://w1", "windows", {}).write(s, "train", "night")
    s, _ = make_window(4)
    with pytest.raises(ShardError, match="json says split='train'"):
        ShardWriter("memory://w2", "windows", {}).write(s, "test", "night")


# ------------------------------------------------------------------ training reader


def test_train_loader_two_ranks_two_workers_equal_batches_exact_values(dataset_root):
    originals = write_windows(dataset_root)
    train_keys = {k for k, (s, _) in originals.items() if s["json"]["split"] == "train"}
    counts = {}
    seen_keys = set()
    for rank in (0, 1):
        loader = train_loader(dataset_root, "train", "night", StreamShape(3, 7, 1, rank, 2, num_workers=2),
                              ReaderConfig(shuffle_buffer=8))
        assert len(loader) == 7
        per_epoch = []
        for _epoch in range(2):
            n = 0
            for batch in loader:
                assert set(batch) == {"frames", "K", "depth", "key", "meta"}
                assert batch["frames"].shape == (3, 3, 3, H, W)
                assert batch["depth"].shape == (3, 1, H, W)
                for i in range(3):
                    assert batch["key"][i] in train_keys  # only the split asked for
                    check_decoded(batch, originals, i)
                    seen_keys.add(batch["key"][i])
                n += 1
            per_epoch.append(n)
        counts[rank] = per_epoch
        assert loader.skips.totals()["bad"] == 0
    assert counts == {0: [7, 7], 1: [7, 7]}
    assert len(seen_keys) > 10  # resampling covers the data, not one shard


def test_train_loader_takes_rank_from_environment(s3_bucket, monkeypatch):
    """rank=None: webdataset's split_by_node reads RANK/WORLD_SIZE (or torch.distributed)."""
    url = s3_bucket + "/ds"
    write_windows(url, n_train=10, n_test=0, per_shard=2)
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "2")
    loader = train_loader(url, "train", "night", StreamShape(2, 3, num_workers=2))
    assert sum(1 for _ in loader) == 3


def test_prior_loader_centred_window(s3_bucket):
    url = s3_bucket + "/priors"
    rng = np.random.default_rng(0)
    stored = {}
    with ShardWriter(url, "priors", {"teacher": "x"}, max_samples_per_shard=3) as w:
        for i in range(7):
            prior = (rng.random((5, H, W)) * 50).astype(np.float16)
            key = f"syn/day_0000/{i:09d}"
            w.write({"__key__": key, "prior.npy": prior,
                     "json": {"schema_version": 1, "teacher_sha256": "ab" * 32,
                              "source_shard": "train-day-000000.tar", "frame_ids": [-2, -1, 0, 1, 2]}},
                    "train", "day")
            stored[i] = prior
    loader = prior_train_loader(url, StreamShape(2, 4, rank=0, world_size=1, num_workers=2), num_frames=3)
    batches = list(loader)
    assert len(batches) == 4
    values = {p.astype(np.float32)[1:4].tobytes() for p in stored.values()}
    for b in batches:
        assert b.shape == (2, 3, 1, H, W) and b.dtype == torch.float32
        for j in range(2):
            assert b[j, :, 0].numpy().tobytes() in values  # exact centred sub-window
    with pytest.raises(DatasetError, match="holds priors, not windows"):
        train_loader(url, "train", "day", StreamShape(2, 2))


# ------------------------------------------------------------------ evaluation reader


def test_eval_exactly_once_two_ranks_two_workers_deterministic(dataset_root):
    originals = write_windows(dataset_root)
    test_keys = sorted(k for k, (s, _) in originals.items() if s["json"]["split"] == "test")
    train_keys = sorted(k for k, (s, _) in originals.items() if s["json"]["split"] == "train")
    for split, expected in (("test", test_keys), ("train", train_keys)):
        runs = []
        for _ in range(2):
            keys = []
            for rank in (0, 1):
                loader = eval_loader(dataset_root, split, rank, 2, batch_size=2, num_workers=2)
                got = []
                for batch in loader:
                    for i in range(len(batch["key"])):
                        check_decoded(batch, originals, i)
                    got += batch["key"]
                assert len(got) == loader.num_samples
                keys += got
            runs.append(keys)
        assert sorted(runs[0]) == expected and len(runs[0]) == len(set(runs[0]))
        assert runs[0] == runs[1]  # deterministic order


def test_eval_fewer_shards_than_ranks_is_exact(s3_bucket):
    url = s3_bucket + "/one"
    originals = write_windows(url, n_train=7, n_test=0, per_shard=100)  # one shard
    keys = []
    sizes = []
    for rank in range(3):
        loader = eval_loader(url, "train", rank, 3, batch_size=4)
        got = [k for b in loader for k in b["key"]]
        sizes.append(len(got))
        keys += got
    assert sorted(keys) == sorted(originals) and len(keys) == 7
    assert sizes == [2, 2, 3]


def test_raw_samples_equal_written_bytes(s3_bucket):
    url = s3_bucket + "/raw"
    originals = write_windows(url, n_train=6, n_test=2, per_shard=4)
    got = {s["__key__"]: s for s in iter_samples(url)}
    assert set(got) == set(originals)
    for key, (written, o) in originals.items():
        raw = got[key]
        for f in FRAME_IDS:
            assert raw[f"frame{f}.png"] == written[f"frame{f}.png"]  # byte for byte
        assert json.loads(raw["json"]) == written["json"]
        depth = np.load(io.BytesIO(raw["depth.npy"]))
        assert depth.dtype == np.float32 and np.array_equal(depth, o["depth"])


# ------------------------------------------------------------------ bad input


def _single_shard_dataset(url, samples, name="train-night-000000.tar"):
    """A dataset whose one shard holds exactly these (possibly bad) samples."""
    info = write_shard(storage.join(url, name), samples)
    write_manifest(url, Manifest(kind="windows", shards=[info], config={}, created="now"))
    return storage.join(url, name)


def _eval_all(url, cfg=None, num_workers=0):
    return [k for b in eval_loader(url, "train", 0, 1, 2, num_workers=num_workers, reader_cfg=cfg)
            for k in b["key"]]


def test_truncated_tar_names_shard_and_key(s3_bucket):
    url = s3_bucket + "/trunc"
    write_windows(url, n_train=5, n_test=0, per_shard=5)
    shard = storage.join(url, "train-night-000000.tar")
    data = storage.read_bytes(shard)
    members = tarfile.open(fileobj=io.BytesIO(data)).getmembers()
    victim = members[len(members) // 2]  # cut inside this member's data
    storage.atomic_write_bytes(shard, data[: victim.offset_data + victim.size // 2])
    key = victim.name.split(".")[0]
    with pytest.raises(ShardError) as err:
        _eval_all(url)
    assert shard in str(err.value) and key in str(err.value) and "truncated or corrupt" in str(err.value)
    assert err.value.url == shard and err.value.key == key
    # in a DataLoader worker the error reaches the main process with the same message
    with pytest.raises(ShardError, match=key):
        list(train_loader(url, "train", "night", StreamShape(2, 3, rank=0, world_size=1, num_workers=2)))
    assert verify_dataset(url) and "sha256" in " ".join(verify_dataset(url))


def test_corrupt_tar_names_shard(tmp_path):
    url = str(tmp_path / "corrupt")
    write_windows(url, n_train=3, n_test=0)
    shard = storage.join(url, "train-night-000000.tar")
    with open(shard, "wb") as f:
        f.write(b"this is not a tar file at all" * 40)
    with pytest.raises(ShardError, match=f"shard {shard}.*truncated or corrupt"):
        _eval_all(url)


def test_missing_entry_names_shard_key_and_entry(s3_bucket):
    url = s3_bucket + "/missing"
    good, _ = make_window(0)
    bad, _ = make_window(1)
    del bad["frame1.png"]
    shard = _single_shard_dataset(url, [good, bad])
    with pytest.raises(ShardError, match=rf"shard {shard}, sample '{bad['__key__']}': missing entry 'frame1.png'"):
        _eval_all(url)


def test_wrong_image_size_names_shard_and_key(s3_bucket):
    url = s3_bucket + "/size"
    bad, _ = make_window(2)
    bad["frame0.png"] = _png(np.zeros((H, W - 4, 3), np.uint8))
    shard = _single_shard_dataset(url, [make_window(0)[0], bad])
    with pytest.raises(ShardError, match=rf"{shard}, sample '{bad['__key__']}': entry 'frame0.png' is 16x20"):
        _eval_all(url)
    # and a reader that expects another size refuses the (consistent) good samples
    url2 = s3_bucket + "/size2"
    _single_shard_dataset(url2, [make_window(0)[0]])
    with pytest.raises(ShardError, match=r"image_size is \[16, 24\], the reader expects \[32, 48\]"):
        _eval_all(url2, ReaderConfig(expected_size=(32, 48)))


def test_unreadable_frame_names_the_entry_and_a_16_bit_one_reads_scaled(tmp_path):
    url = str(tmp_path / "frames")
    broken, _ = make_window(3)
    broken["frame1.png"] = broken["frame1.png"][: len(broken["frame1.png"]) // 2]
    shard = _single_shard_dataset(url, [broken])
    with pytest.raises(ShardError, match=rf"{shard}, sample '{broken['__key__']}': entry 'frame1.png' is not a "
                                         r"readable image"):
        _eval_all(url)
    deep, _ = make_window(4)
    buf = io.BytesIO()
    Image.fromarray(np.full((H, W), 40000, np.uint16)).save(buf, format="PNG")
    deep["frame-1.png"] = buf.getvalue()
    url = str(tmp_path / "deep")
    _single_shard_dataset(url, [deep])
    frames = next(iter(eval_loader(url, "train", 0, 1, 1)))["frames"][0]
    assert torch.allclose(frames[0], torch.full_like(frames[0], 156 / 255))  # 40000 / 257, rounded


def test_unknown_schema_version_names_shard_and_key(s3_bucket):
    url = s3_bucket + "/schema"
    bad, _ = make_window(5)
    bad["json"]["schema_version"] = 99
    shard = _single_shard_dataset(url, [bad])
    with pytest.raises(ShardError, match=rf"{shard}, sample '{bad['__key__']}': unknown schema version 99"):
        _eval_all(url)
    # an unknown manifest version is refused before any shard is read
    raw = json.loads(storage.read_bytes(storage.join(url, "manifest.json")))
    raw["schema_version"] = 2
    storage.atomic_write_bytes(storage.join(url, "manifest.json"), json.dumps(raw).encode())
    with pytest.raises(DatasetError, match=r"manifest.json: unknown schema version 2"):
        read_manifest(url)


def test_wrong_depth_dtype_names_key(s3_bucket):
    url = s3_bucket + "/dtype"
    bad, _ = make_window(6)
    bad["depth.npy"] = np.zeros((H, W), np.float64)
    _single_shard_dataset(url, [bad])
    with pytest.raises(ShardError, match=rf"{bad['__key__']}': depth.npy is float64"):
        _eval_all(url)


def test_missing_shard_and_unreachable_endpoint(s3_bucket, monkeypatch):
    url = s3_bucket + "/gone"
    write_windows(url, n_train=4, n_test=0, per_shard=2)
    shard1 = storage.join(url, "train-night-000001.tar")
    storage.remove(shard1)
    with pytest.raises(ShardError, match=f"shard {shard1}: listed in the manifest but missing"):
        _eval_all(url)
    # the bucket becomes unreachable after the loader was built (manifest read)
    loader = eval_loader(url, "train", 0, 1, 2)
    from tests.fixtures.s3 import free_port

    dead = f"http://127.0.0.1:{free_port()}"
    monkeypatch.setenv("AWS_ENDPOINT_URL", dead)
    monkeypatch.setenv("DASP_S3_MAX_ATTEMPTS", "1")
    monkeypatch.setenv("DASP_S3_CONNECT_TIMEOUT", "1")
    monkeypatch.setenv("DASP_S3_STREAM_RETRY_S", "1")  # the stream's own retries: short here
    shard0 = storage.join(url, "train-night-000000.tar")
    with pytest.raises(ShardError, match=f"shard {shard0}: cannot open"):
        list(loader)
    with pytest.raises(DatasetError, match=f"cannot read {url}/manifest.json"):
        read_manifest(url)


def test_nonexistent_bucket(s3_server):
    with pytest.raises(ManifestNotFound, match="no manifest.json at s3://no-such-bucket-dasp/ds"):
        read_manifest("s3://no-such-bucket-dasp/ds")


# ------------------------------------------------------------------ skip policy


def _dataset_with_bad(url, n_good, n_bad):
    samples = [make_window(i)[0] for i in range(n_good)]
    for j in range(n_bad):
        bad = make_window(500 + j)[0]
        del bad["frame-1.png"]
        samples.insert((j + 1) * n_good // (n_bad + 1), bad)
    _single_shard_dataset(url, samples)


def test_skip_policy_counts_and_fails_past_fraction(s3_bucket):
    url = s3_bucket + "/skip"
    _dataset_with_bad(url, 40, 1)
    cfg = ReaderConfig(on_error="skip", max_skip_fraction=0.05, min_samples_for_fraction=10)
    loader = eval_loader(url, "train", 0, 1, 4, reader_cfg=cfg)
    keys = [k for b in loader for k in b["key"]]
    assert len(keys) == 40
    assert loader.skips.totals() == {"bad": 1, "seen": 41, "fraction": 1 / 41}
    assert "missing entry 'frame-1.png'" in loader.skips.examples[0]
    strict = ReaderConfig(on_error="skip", max_skip_fraction=0.01, min_samples_for_fraction=10)
    with pytest.raises(SkipLimitExceeded, match=r"skipped 1 bad samples of 21 seen .*missing entry"):
        list(eval_loader(url, "train", 0, 1, 4, reader_cfg=strict))
    with pytest.raises(ShardError, match="missing entry"):  # the default policy is fail
        list(eval_loader(url, "train", 0, 1, 4))


def test_skip_policy_in_training_workers(s3_bucket):
    url = s3_bucket + "/skiptrain"
    _dataset_with_bad(url, 20, 2)
    lenient = ReaderConfig(on_error="skip", max_skip_fraction=0.5, min_samples_for_fraction=10,
                           shuffle_buffer=4)
    loader = train_loader(url, "train", "night", StreamShape(2, 10, rank=0, world_size=1, num_workers=2), lenient)
    assert sum(1 for _ in loader) == 10
    totals = loader.skips.totals()
    assert totals["bad"] >= 1 and totals["seen"] >= 20  # summed over both workers
    strict = ReaderConfig(on_error="skip", max_skip_fraction=0.01, min_samples_for_fraction=10,
                          shuffle_buffer=4)
    with pytest.raises(SkipLimitExceeded, match="max_skip_fraction=0.01"):
        list(train_loader(url, "train", "night", StreamShape(2, 30, rank=0, world_size=1, num_workers=2), strict))


# ------------------------------------------------------------------ commands


def test_data_inspect_and_verify_commands(s3_bucket, tmp_path, capsys):
    from pipeline.cli import main
    from pipeline.commands import data as data_cmd  # noqa: F401 - the module under test

    url = s3_bucket + "/cli"
    write_windows(url, n_train=6, n_test=3, per_shard=4)
    sheet = str(tmp_path / "sheet.png")
    assert main(["data", "inspect", url, "--sheet", sheet, "-n", "3"]) == 0
    out = capsys.readouterr().out
    assert "train  night         6" in out and "test   night         3" in out
    img = np.asarray(Image.open(sheet))
    assert img.ndim == 3 and img.shape[0] >= 3 * H and img.shape[1] >= 4 * W
    assert main(["data", "verify", url]) == 0
    shard = storage.join(url, "test-night-000000.tar")
    data = bytearray(storage.read_bytes(shard))
    data[600] ^= 0xFF
    storage.atomic_write_bytes(shard, bytes(data))
    assert main(["data", "verify", url]) == 1
    assert "test-night-000000.tar: sha256" in capsys.readouterr().err
    assert main(["data", "inspect", s3_bucket + "/nothing"]) == 1
    assert "no manifest.json" in capsys.readouterr().err


# ------------------------------------------------------------------ GT ego-motion


def _pose(x, z, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    return [[c, 0.0, s, x], [0.0, 1.0, 0.0, -1.65], [-s, 0.0, c, z], [0.0, 0.0, 0.0, 1.0]]


def test_windows_carry_gt_relative_poses_and_stay_readable_without(tmp_path):
    url = str(tmp_path / "poses")
    with_poses, _ = make_window(0, "train", "night")
    cam_to_world = [_pose(0.1, 10.0, 0.01), _pose(0.12, 10.56, 0.015), _pose(0.15, 11.1, 0.02)]
    with_poses["json"]["poses"] = cam_to_world
    without, _ = make_window(1, "train", "night")
    _single_shard_dataset(url, [with_poses, without])
    batches = list(eval_loader(url, "train", 0, 1, 1))
    by_key = {b["key"][0]: b for b in batches}
    got = by_key[with_poses["__key__"]]["pose_gt"][0]
    P = [np.array(p) for p in cam_to_world]
    for j in range(3):  # T_t->s = inv(P_s) @ P_t, identity for the target
        np.testing.assert_allclose(got[j].numpy(), np.linalg.inv(P[j]) @ P[1], atol=1e-5)
    assert np.isclose(float(got[2][:3, 3].norm()), np.linalg.norm(P[2][:3, 3] - P[1][:3, 3]), atol=1e-5)
    assert "pose_gt" not in by_key[without["__key__"]]


def test_malformed_poses_name_the_shard_key_and_field(tmp_path):
    url = str(tmp_path / "bad-poses")
    bad, _ = make_window(0, "train", "night")
    bad["json"]["poses"] = [_pose(0, 0)] * 2  # 2 poses for 3 frames
    shard = _single_shard_dataset(url, [bad])
    with pytest.raises(ShardError, match="poses") as err:
        _eval_all(url)
    assert shard in str(err.value) and bad["__key__"] in str(err.value)


def test_sample_builders_satisfy_the_contract_and_round_trip(tmp_path):
    """window_sample and prior_sample (the one builder of each kind) write shards the reader
    decodes back to the values given."""
    from pipeline.shards.samples import WindowFrames, WindowPlace, prior_sample, window_sample
    from pipeline.sources.common import encode_png

    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in FRAME_IDS]
    depth = rng.uniform(1, 50, (H, W)).astype(np.float32)
    poses = [np.eye(4) for _ in FRAME_IDS]
    poses[2][0, 3] = 0.5
    place = WindowPlace("ds", "s0", "train", "night")
    sample = window_sample(place, WindowFrames(FRAME_IDS, [10, 20, 30], [encode_png(im) for im in images]),
                           K=np.diag([20.0, 20.0, 1.0]), image_size=(H, W), depth=depth, poses=poses)
    assert sample["__key__"] == "ds/s0/20"  # the timestamp of frame 0
    url = str(tmp_path / "w")
    with ShardWriter(url, "windows", {}) as w:
        w.write(sample, "train", "night")
    (got,) = list(iter_samples(url, decode=True))
    np.testing.assert_array_equal((got["frames"] * 255).round().byte().permute(0, 2, 3, 1).numpy(), np.stack(images))
    np.testing.assert_array_equal(got["depth"][0].numpy(), depth)
    assert got["pose_gt"][2, 0, 3].item() == pytest.approx(-0.5)  # T_t->s of a camera 0.5 m to the right
    with pytest.raises(ValueError, match="one frame and one timestamp"):
        window_sample(place, WindowFrames(FRAME_IDS, [1], [b""] * 3), K=np.eye(3), image_size=(H, W))

    prior = rng.uniform(1, 50, (3, H, W))
    url = str(tmp_path / "p")
    with ShardWriter(url, "priors", {}) as w:
        w.write(prior_sample(key="ds/s0/20", teacher_sha256="0" * 64, source_shard="train-night-000000.tar",
                             frame_ids=FRAME_IDS, prior=prior), "train", "night")
    (got,) = list(iter_samples(url, decode=True))
    np.testing.assert_allclose(got["prior"][:, 0].numpy(), prior.astype(np.float16).astype(np.float32))


def test_next_object_store_shard_opens_while_the_current_one_is_read(s3_bucket, monkeypatch):
    """The reader does not wait for a shard's last sample to be taken before it opens the
    next shard; and a pass stopped early closes the shard it opened ahead."""
    import threading

    from pipeline.shards import loaders

    url = s3_bucket + "/ahead"
    write_windows(url, n_train=6, n_test=0, per_shard=2)  # three shards of two samples
    second_opened = threading.Event()
    opened = []

    real_open_shard = loaders.open_shard

    def spy(shard_url):
        stream = real_open_shard(shard_url)
        opened.append(stream)
        if shard_url.endswith("-000001.tar"):
            second_opened.set()
        return stream

    monkeypatch.setattr(loaders, "open_shard", spy)
    keys, waited = [], []
    for batch in eval_loader(url, "train", 0, 1, 1):
        keys.extend(batch["key"])
        if len(keys) == 2:  # the first shard's last sample: the second must be open already
            waited.append(second_opened.wait(timeout=10))
    assert waited == [True] and len(keys) == 6 and len(opened) == 3
    assert all(s.closed for s in opened)

    opened.clear()
    it = iter(eval_loader(url, "train", 0, 1, 1))
    next(it)
    it.close()  # stopped inside the first shard: the second, opened ahead, is closed too
    for _ in range(100):
        if len(opened) == 2 and all(s.closed for s in opened):
            break
        threading.Event().wait(0.05)
    assert len(opened) == 2 and all(s.closed for s in opened)

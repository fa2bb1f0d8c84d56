"""S3 that fails mid-stream, as networks do: a loopback TCP proxy in front of moto resets
every connection for a while. A short outage costs time, not samples; a long one fails
with an error naming the shard."""

import time

import pytest

from pipeline.shards import StreamShape, eval_loader, read_manifest, train_loader
from pipeline.shards.schema import ShardError
from tests.fixtures.s3 import FlakyProxy
from tests.pipeline.conftest import s3_dataset, tiny_synthetic_config

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def s3_windows(s3_server):
    return s3_dataset(s3_server, "outage-tests", tiny_synthetic_config(num_val_sequences=3, max_samples_per_shard=4))


def _val_keys(url):
    keys = []
    for batch in eval_loader(url, split="val", batch_size=2):
        keys.extend(batch["key"])
    return keys


def _shard_bytes(s3_server, url):
    bucket, prefix = url.removeprefix("s3://").split("/", 1)
    objs = s3_server.client().list_objects_v2(Bucket=bucket, Prefix=prefix)["Contents"]
    return sum(o["Size"] for o in objs if "/val-" in o["Key"])


def test_short_outage_mid_stream_loses_no_sample(s3_windows, s3_server, monkeypatch):
    expected = _val_keys(s3_windows)
    manifest = read_manifest(s3_windows)
    assert len(expected) == sum(s.num_samples for s in manifest.shards if s.split == "val") >= 8
    # Drop every connection once half of the val shards' bytes have gone through (so in the
    # middle of a shard's body), and refuse connections for 8 s. botocore gets one attempt
    # with a 1 s connect timeout, so that the inner retries (s3fs's own, about 2 s) end well
    # inside the outage and the reader's stream retry is what rides it out. With the defaults
    # (3 attempts, 5 s connect timeout) a loaded machine once let s3fs outlast the outage
    # silently: no sample lost, but no warning either (CI, 2026-12-15).
    proxy = FlakyProxy(s3_server.port, fail_after_bytes=_shard_bytes(s3_server, s3_windows) // 2, outage_s=8.0)
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.endpoint_url)
        monkeypatch.setenv("DASP_S3_MAX_ATTEMPTS", "1")
        monkeypatch.setenv("DASP_S3_CONNECT_TIMEOUT", "1")
        monkeypatch.setenv("DASP_S3_STREAM_RETRY_S", "30")
        t0 = time.monotonic()
        with pytest.warns(UserWarning, match=r"read failed at byte \d+ .*retrying"):
            keys = _val_keys(s3_windows)
        elapsed = time.monotonic() - t0
    finally:
        proxy.close()
    assert proxy.outages == 1 and elapsed >= 8.0  # the outage happened, and was waited out
    assert keys == expected  # every sample exactly once, in order


def test_stream_resumes_at_the_byte_it_reached(s3_windows, s3_server, monkeypatch):
    """Small ranged reads, so that the drop comes after several blocks: the reopened stream
    seeks to where it was, and the bytes equal the object's."""
    from pipeline.storage import PrefetchReader, open_url, read_bytes

    shard = read_manifest(s3_windows).shards[0]
    url = f"{s3_windows}/{shard.name}"
    expected = read_bytes(url)
    assert len(expected) > 8 * 2**12  # the drop, at half the bytes, comes after several 4 KiB blocks
    proxy = FlakyProxy(s3_server.port, fail_after_bytes=len(expected) // 2, outage_s=5.0)
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.endpoint_url)
        monkeypatch.setenv("DASP_S3_MAX_ATTEMPTS", "1")
        reader = PrefetchReader(lambda: open_url(url, "rb", block_size=2**12), url, block_size=2**12, retry_s=30)
        with pytest.warns(UserWarning, match=r"read failed at byte [1-9]\d+"):
            got = b"".join(iter(lambda: reader.read(10_000), b""))
        reader.close()
    finally:
        proxy.close()
    assert proxy.outages == 1 and reader.retries >= 1
    assert got == expected


def test_long_outage_fails_naming_the_shard(s3_windows, s3_server, monkeypatch):
    proxy = FlakyProxy(s3_server.port, fail_after_bytes=_shard_bytes(s3_server, s3_windows) // 2, outage_s=120.0)
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.endpoint_url)
        monkeypatch.setenv("DASP_S3_STREAM_RETRY_S", "2")
        monkeypatch.setenv("DASP_S3_MAX_ATTEMPTS", "1")
        monkeypatch.setenv("DASP_S3_CONNECT_TIMEOUT", "1")
        t0 = time.monotonic()
        with pytest.raises(ShardError, match=rf"shard {s3_windows}/val-[a-z]+-\d+\.tar.*(storage failure|cannot open)"), \
                pytest.warns(UserWarning):
            _val_keys(s3_windows)
        assert time.monotonic() - t0 < 60
    finally:
        proxy.close()


def _train_keys(url, steps=6):
    loader = train_loader(url, "train", "night", StreamShape(2, steps, seed=3, num_workers=0))
    return [key for batch in loader for key in batch["key"]]


def test_503_burst_mid_stream_loses_no_training_sample(s3_windows, s3_server, monkeypatch):
    """The training reader through S3 throttling: every open connection drops mid-body, then
    every request gets 503 Slow Down for 6 s. The epoch's samples are the ones a quiet store
    gives, in the same order."""
    expected = _train_keys(s3_windows)
    assert len(expected) == 12
    bucket, prefix = s3_windows.removeprefix("s3://").split("/", 1)
    objs = s3_server.client().list_objects_v2(Bucket=bucket, Prefix=prefix)["Contents"]
    night_bytes = sum(o["Size"] for o in objs if "/train-night-" in o["Key"])
    proxy = FlakyProxy(s3_server.port, fail_after_bytes=night_bytes // 3, outage_s=6.0, refuse="503")
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", proxy.endpoint_url)
        monkeypatch.setenv("DASP_S3_MAX_ATTEMPTS", "1")  # botocore's own retries end inside the burst
        monkeypatch.setenv("DASP_S3_CONNECT_TIMEOUT", "1")
        monkeypatch.setenv("DASP_S3_STREAM_RETRY_S", "30")
        with pytest.warns(UserWarning, match=r"read failed at byte \d+ .*retrying"):
            keys = _train_keys(s3_windows)
    finally:
        proxy.close()
    assert proxy.outages == 1 and proxy.refused >= 1  # the 503s were served, and ridden out
    assert keys == expected


def test_proxy_keeps_an_idle_connection(s3_server):
    """Between outages the proxy is a wire: a connection left idle for longer than its 5 s
    connect bound still carries the request sent after (the bound once cut every idle
    upstream, so keep-alive connections died at 5 s)."""
    import socket

    proxy = FlakyProxy(s3_server.port)
    try:
        with socket.create_connection(("127.0.0.1", proxy.port), timeout=10) as conn:
            time.sleep(6)
            conn.sendall(b"GET /moto-api/ HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n")
            reply = conn.recv(64)
        assert reply.startswith(b"HTTP/1.") and b" 200 " in reply, reply
        assert proxy.outages == 0
    finally:
        proxy.close()

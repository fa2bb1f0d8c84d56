"""benchmarks/bench_gpu.py runs unchanged on the CPU at its tiny size: every mode is measured
or skipped with a reason, and the JSON names the machine."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(300)
@pytest.mark.slow  # trains DASP and baseline steps, exports ONNX, compiles
def test_bench_gpu_tiny_on_cpu(tmp_path):
    out = tmp_path / "gpu.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_gpu.py"), "--tiny", "--device", "cpu",
                           "--output", str(out)], capture_output=True, text=True, timeout=280, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["machine"]["cpu_count"] >= 1 and data["device"] == "cpu" and data["device_name"] is None
    rows = {(r["mode"], r["batch"]): r for r in data["inference"]}
    assert set(rows) == {(m, b) for m in ("eager", "bf16", "compile", "cuda_graph", "onnxruntime") for b in (1, 2)}
    for b in (1, 2):
        assert rows["eager", b]["fps"] > 0 and rows["eager", b]["median_s"] > 0
        for mode in ("bf16", "compile", "cuda_graph"):
            assert "CUDA" in rows[mode, b]["skipped"]  # skipped with the reason, not dropped
        onnx = rows["onnxruntime", b]
        assert onnx["fps"] > 0 and "skipped" not in onnx  # onnxruntime is a requirement: it runs here
    steps = {s["stage"]: s for s in data["training"]["steps"]}
    assert set(steps) == {"dasp", "night_baseline"}
    assert all(s["samples_per_s"] > 0 and s["precision"] == "fp32" for s in steps.values())
    # Reported, not judged: a timing ratio is the benchmark's output (it read 0.90 here once with
    # a training run beside the test, although the DASP step does more work).
    assert data["training"]["dasp_vs_night_step"] > 0
    cpu_decode, gpu_decode = data["jpeg_decode"]
    assert cpu_decode["frames"] == 6 and cpu_decode["frames_per_s"] > 0
    assert "CUDA" in gpu_decode["skipped"]

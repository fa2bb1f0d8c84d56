"""benchmarks/bench_step.py: the step it times is the trainer's, a channels_last step computes
the same losses, and its phase and layout figures hold together."""

import pytest

from benchmarks import bench_step  # by its package name: the spawned DDP ranks import it again


@pytest.mark.parametrize("stage", ["night_baseline", "dasp"])
def test_channels_last_step_matches_the_eager_step(stage):
    """Same seed, same batch: the losses of two steps agree to float32 rounding, channels_last
    or not (oneDNN picks other kernels, so not bit for bit)."""
    method = bench_step.stage_method(stage, 64, 96)
    assert method.discriminator.enabled == (stage == "dasp")
    runs = [bench_step.Step(method, 2, memory_format) for memory_format in ("contiguous", "channels_last")]
    for _ in range(2):  # the second step runs on weights the first one updated
        eager, last = (run() for run in runs)
        assert eager.keys() == last.keys() and "loss_self" in eager
        for key in eager:
            assert last[key] == pytest.approx(eager[key], rel=1e-3, abs=1e-5), key


def test_summary_names_the_best_layout_and_its_speedup_over_todays():
    """Hand-made figures: 8 samples per step, 80 GFLOP a step, peaks 40 and 100 GFLOP/s."""
    row = {"flops_per_step": 80e9, "achieved_gflops": 40.0, "levers_s": {"eager": 2.0, "channels_last": 1.0},
           "layouts": {"1_process_x_2_threads_batch_8": {"samples_per_s": 4.0},
                       bench_step.TODAY: {"samples_per_s": 2.0}}}
    headline = bench_step.summary(row, {"matmul_2048_gflops": 40.0, "conv3x3_64_gflops": 100.0})
    assert headline["best_layout"] == "1_process_x_2_threads_batch_8_channels_last"
    assert headline["samples_per_s"]["1_process_x_2_threads_batch_8_channels_last"] == 8.0
    assert headline["speedup"] == 4.0  # 8 samples/s against today's 2
    assert headline["fraction_of_peak"] == 0.4  # 40 GFLOP/s of the higher peak, 100
    assert headline["best_fraction_of_peak"] == pytest.approx(0.8)  # 80 GFLOP x 1 step/s


def test_best_fraction_of_peak_is_never_under_the_eager_steps():
    """When the one-process eager step is the best layout, both fractions come from one timing;
    rounded two ways they once differed by an ulp the wrong way. 233 of 2000 random rows did
    before the fix (these are the first two)."""
    for flops, eager_s, top in ((176168499588.70056, 0.9585593675952564, 98.7806544121085),
                                (146951011973.79312, 1.0442121275427434, 171.74430627618176)):
        row = {"flops_per_step": flops, "achieved_gflops": flops / eager_s / 1e9, "levers_s": {"eager": eager_s},
               "layouts": {"1_process_x_2_threads_batch_8": {"samples_per_s": bench_step.GLOBAL_BATCH / eager_s},
                           bench_step.TODAY: {"samples_per_s": 1.0}}}
        headline = bench_step.summary(row, {"matmul_2048_gflops": top})
        assert headline["best_layout"] == "1_process_x_2_threads_batch_8"
        assert headline["fraction_of_peak"] <= headline["best_fraction_of_peak"]


@pytest.mark.slow  # spawns 2 DDP ranks
def test_bench_step_figures_hold_together(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_step.common, "RESULTS", tmp_path)
    results = bench_step.main(["--sizes", "64x96", "--repeats", "1", "--name", "tiny"])
    assert (tmp_path / "tiny.json").exists()
    entry = results["sizes"]["64x96"]
    assert entry["peak"]["matmul_2048_gflops"] > 0 and entry["peak"]["conv3x3_64_gflops"] > 0
    baseline, dasp = entry["night_baseline"], entry["dasp"]
    assert dasp["flops_per_step"] > baseline["flops_per_step"] > 0  # DASP adds depth on 3 frames and D
    for row in (baseline, dasp):
        phases = row["phases_s"]
        assert phases["photometric_ssim_l1"] <= phases["loss_self_forward"] < phases["step"]
        assert phases["backward_and_rest"] > 0
        assert row["achieved_gflops"] == pytest.approx(row["flops_per_step"] / row["levers_s"]["eager"] / 1e9)
        assert {"eager", "channels_last"} <= row["levers_s"].keys()
        assert row["grad_mib"] > 0 and row["allreduce_g_s"] > 0
    assert "discriminator_forward" in dasp["phases_s"] and "discriminator_forward" not in baseline["phases_s"]
    for key, row in (("baseline_64x96", baseline), ("dasp_64x96", dasp)):
        headline = results[key]
        assert headline["speedup"] == pytest.approx(max(headline["samples_per_s"].values())
                                                    / row["layouts"][bench_step.TODAY]["samples_per_s"])
        assert headline["speedup"] >= 1 and 0 < headline["fraction_of_peak"] <= headline["best_fraction_of_peak"]

"""The study's domain-gap table and adversarial figures, computed from a real MLflow store
whose runs hold known values."""

import math

import numpy as np
import pytest

from pipeline.study import diagnostics as diag


@pytest.fixture()
def store(tmp_path):
    import mlflow

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = mlflow.MlflowClient(uri)
    exp = client.create_experiment("diag")

    def run(metrics: dict, histories: dict | None = None) -> str:
        run_id = client.create_run(exp).info.run_id
        for k, v in metrics.items():
            client.log_metric(run_id, k, v, step=300)
        for k, points in (histories or {}).items():
            for step, v in points.items():
                client.log_metric(run_id, k, v, step=step)
        client.set_terminated(run_id)
        return run_id

    steps = range(10, 110, 10)  # 10 logged steps: the final 20 % is steps 90 and 100
    dasp_runs = [
        run({"test/abs_rel_60": 0.2, "test/const_abs_rel_60": 0.5, "test_day/abs_rel_60": 0.1,
             "test_day/const_abs_rel_60": 0.4},
            {"train/d_real": {s: 0.8 for s in steps}, "train/d_fake": {s: s / 100 for s in steps},
             "train/grad_ratio": {s: 0.01 for s in steps}}),
        run({"test/abs_rel_60": 0.3, "test/const_abs_rel_60": 0.5, "test_day/abs_rel_60": 0.2,
             "test_day/const_abs_rel_60": 0.4},
            {"train/d_real": {s: 0.6 for s in steps} | {110: 0.0},  # step 110 only here: not common
             "train/d_fake": {s: s / 100 + 0.1 for s in steps}, "train/grad_ratio": {s: 0.03 for s in steps}}),
    ]
    teacher = run({"test/abs_rel_60": 0.45, "test/const_abs_rel_60": 0.5})  # no day metrics logged
    rows = {"teacher": {"label": "day teacher", "run_ids": [teacher]},
            "dasp": {"label": "DASP", "run_ids": dasp_runs + [None, "0" * 32]}}  # the last: not in this store
    return client, rows


def test_domain_gap_is_the_ratio_to_the_constant_per_domain(store):
    client, rows = store
    gap = {(g["row"], g["domain"]): g for g in diag.domain_gap(client, rows)}
    assert set(gap) == {("teacher", "night"), ("dasp", "night"), ("dasp", "day")}
    night = gap["dasp", "night"]
    assert night["ratio"]["values"] == pytest.approx([0.4, 0.6])
    assert night["ratio"]["mean"] == pytest.approx(0.5) and night["ratio"]["std"] == pytest.approx(math.sqrt(0.02))
    assert gap["dasp", "day"]["ratio"]["mean"] == pytest.approx(0.375)
    assert gap["teacher", "night"]["ratio"] == {"mean": pytest.approx(0.9), "std": 0.0, "n": 1, "values": [pytest.approx(0.9)]}
    md = diag.domain_gap_markdown(list(gap.values()))
    assert "| DASP | 0.250 ± 0.071 | 0.500 ± 0.000 | 0.50 ± 0.14 | 0.150 ± 0.071 | 0.400 ± 0.000 | 0.38 ± 0.18 |" in md
    assert "| day teacher | 0.450 | 0.500 | 0.90 | – | – | – |" in md


def test_adversarial_curves_average_seeds_over_common_steps(store, tmp_path):
    client, rows = store
    curves = diag.adversarial_curves(client, {"dasp": rows["dasp"]})["dasp"]
    real, fake = curves["train/d_real"], curves["train/d_fake"]
    assert real["steps"] == list(range(10, 110, 10))  # step 110 was logged by one seed only
    assert real["mean"] == pytest.approx([0.7] * 10) and real["min"] == pytest.approx([0.6] * 10)
    # Each seed's final 20 % (steps 90, 100): 0.95 and 1.05.
    assert fake["final"]["values"] == pytest.approx([0.95, 1.05])
    assert curves["train/grad_ratio"]["final"]["mean"] == pytest.approx(0.02)
    assert "train/loss_d" not in curves  # never logged
    md = diag.adversarial_markdown({"dasp": curves})
    assert "| DASP | 0.700 ± 0.141 | 1.000 ± 0.071 | -0.300 ± 0.212 | 0.0200 ± 0.0141 | – |" in md
    assert diag.plot_adversarial({"dasp": curves}, tmp_path / "adv.png")
    assert diag.plot_domain_gap(diag.domain_gap(client, rows), tmp_path / "gap.png")
    assert (tmp_path / "adv.png").stat().st_size > 1000 and (tmp_path / "gap.png").stat().st_size > 1000
    assert not diag.plot_adversarial({}, tmp_path / "none.png") and not (tmp_path / "none.png").exists()


def test_normalisation_divides_each_map_by_its_own_mean(tmp_path):
    maps = np.array([[[1.0, 1.0], [1.0, 13.0]], [[2.0, 2.0], [2.0, 2.0]]])  # means 4 and 2
    values = diag.normalised_values(maps)
    assert values.tolist() == [0.25, 0.25, 0.25, 3.25, 1.0, 1.0, 1.0, 1.0]
    assert diag.normalised_values(maps * 7.0).tolist() == pytest.approx(values.tolist())  # scale-free
    stats = diag.normalisation_stats({"maps": values})["maps"]
    assert stats["beyond_3x_mean"] == pytest.approx(1 / 8) and stats["pixels"] == 8
    assert stats["median"] == pytest.approx(1.0)
    assert "| maps | " in diag.normalisation_markdown({"maps": stats})
    assert diag.plot_normalisation({"maps": values}, tmp_path / "n.png")

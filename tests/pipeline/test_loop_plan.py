"""The loop's plan: the stage's settings derived once, and one set of cadence rules."""

from pipeline.config import load_job_config
from pipeline.train.loop import LoopPlan


def _plan(stage, world=2, **train):
    job = load_job_config(None, [f"stage={stage}", "method.optim.batch_size=4", "data.prior_url=somewhere",
                                 *(f"train.{k}={v}" for k, v in train.items())])
    return LoopPlan.from_loop_config({"job": job.model_dump(mode="json"), "run_id": "r1", "steps_per_epoch": 5,
                                      "total_steps": 10, "best_url": "/x/best/checkpoint.pt"}, world)


def test_the_plan_derives_the_stage_once():
    dasp, baseline = _plan("dasp"), _plan("night_baseline", world=4)
    assert (dasp.domain, dasp.adversarial, dasp.batch_per_worker) == ("night", True, 2)
    assert (baseline.domain, baseline.adversarial, baseline.batch_per_worker) == ("night", False, 1)
    assert _plan("day").domain == "day" and not _plan("day").adversarial
    assert dasp.checkpoint_extra() == {"mlflow_run_id": "r1", "steps_per_epoch": 5}
    assert dasp.fault_marker is None and dasp.best_url == "/x/best/checkpoint.pt"


def test_each_cadence_fires_on_its_multiples_and_at_the_last_step():
    plan = _plan("dasp", log_every=3, eval_every=4, checkpoint_every=6)
    steps = range(1, 11)
    assert [s for s in steps if plan.logs_at(s)] == [3, 6, 9, 10]
    assert [s for s in steps if plan.validates_at(s)] == [4, 8, 10]
    assert [s for s in steps if plan.checkpoints_at(s)] == [6, 10]
    assert [s for s in steps if plan.is_last(s)] == [10]

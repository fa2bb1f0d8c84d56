"""`dasp eval` as a job: evaluate a checkpoint, print the paper-style table, log it to MLflow
(shared by the CLI, the quickstart and the thin `jobs/evaluate.py` entry point)."""

from __future__ import annotations

import os

from pipeline import tracking
from pipeline.config import JobConfig
from pipeline.evaluate import evaluate_checkpoint


def evaluate_job(job: JobConfig, checkpoint: str, data_url: str, split: str = "test",
                 name: str | None = None, log: bool = True, title: str = "",
                 domain: str = "night") -> "EvalResult":  # noqa: F821
    """Evaluate, print the paper-style table, and log it (and the pictures) to MLflow."""
    job = job.resolved()
    result = evaluate_checkpoint(checkpoint, data_url, split, job.eval, domain=domain,
                                 tracking_uri=job.tracking.tracking_uri)
    print(result.table(title or os.path.basename(os.path.dirname(os.path.abspath(checkpoint)))))
    print(f"({result.count} images, split {split}/{domain} of {data_url})")
    if log and job.tracking.enabled:
        run_name = name or f"eval-{os.path.basename(os.path.normpath(checkpoint))}"
        with tracking.run(job.tracking.tracking_uri, job.tracking.experiment, run_name,
                          run_key=f"eval/{run_name}/{split}/{domain}",
                          params={"checkpoint": checkpoint, "data": data_url, "split": split, "domain": domain,
                                  "eval.caps": job.eval.caps, "eval.min_depth": job.eval.min_depth},
                          tags={"stage": "eval"}, resume=False, datasets=[(data_url, "evaluation")],
                          description=f"Evaluation of {checkpoint} on the {split}/{domain} windows of {data_url}: "
                                      f"abs_rel@60 {result.metrics.get(60.0, {}).get('abs_rel', float('nan')):.4f} "
                                      f"over {result.count} images.",
                          artifact_location=job.tracking.artifact_location) as logger:
            logger.metrics({f"test/{k}": v for k, v in result.flat_metrics().items()}, step=0)
            logger.text(result.table(), "eval/table.md")
            logger.text(result.to_json(), "eval/metrics.json")
            if result.picture is not None:
                logger.image(result.picture, "depth/test.png")
        result.run_id = logger.run_id
    return result

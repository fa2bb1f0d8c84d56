# The teacher job: the day model's prior depth sequences for every day training window.
windows_url: demo_runs/data/synthetic       # source windows (train/day)
split: train
domain: day
checkpoint: demo_runs/teacher/checkpoint.pt # a day-stage checkpoint, or a Monodepth2 release folder
out_url: demo_runs/data/priors
batch_size: 16           # frames per forward pass
executor: ray            # ray: a Ray Data actor pool; local: a loop in this process (no Ray start-up)
concurrency: 2           # Ray Data actors
num_gpus_per_actor: 0    # 1 on a GPU cluster
num_cpus_per_actor: 1
tracking:
  # (no tracking_uri: $MLFLOW_TRACKING_URI where set, else sqlite:///demo_runs/mlflow.db)
  experiment: dasp-demo

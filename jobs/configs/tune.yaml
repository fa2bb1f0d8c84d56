# The default search: DASP on the synthetic demo data (run `dasp quickstart` first, for the
# windows and the teacher's priors). Every key is documented in pipeline/tune/config.py (TuneConfig);
# `dasp tune --config jobs/configs/tune.yaml num_samples=4 job.train.max_steps=30` overrides any.
# Interrupted? `dasp tune --config jobs/configs/tune.yaml --resume` keeps the finished trials.
name: demo-tune                 # folder under storage_path, and the MLflow parent run
base: demo.yaml                 # the training varied (relative to this file's folder)
job:                            # overrides of the base for every trial (shorter than the demo run)
  train:
    max_steps: 60
    steps_per_epoch: 20         # fixed, so that decay_epochs below means the same in every trial
    eval_every: 20              # one Tune iteration = one evaluation (ASHA's time unit)
    checkpoint_every: 20        # a multiple of eval_every; killed trials resume from here
    num_checkpoints_kept: 1
    log_every: 10
  tracking:
    log_checkpoints: false      # trials keep their checkpoints in Ray storage; best.yaml is the result
    log_model: false
search: optuna                  # optuna (TPE) | random
seed: 0
num_samples: 8
max_concurrent_trials: 2        # see docs/tuning.md for sizing it on a GPU cluster
workers_per_trial: 1            # Ray Train workers per trial (DDP ranks)
cpus_per_worker: 1
use_gpu: false                  # true: one GPU per worker
asha:                           # early stopping on val_abs_rel_60 (min)
  grace_period: 1               # evaluations before a trial can be stopped
  reduction_factor: 2
  max_t: 3                      # evaluations of a full trial (60 / 20)
storage_path: demo_runs/tune
space:                          # dotted JobConfig key -> distribution; any training key works
  method.loss.lambda_photo:  {type: loguniform, lower: 0.23, upper: 2.1}    # lambda_1, paper 0.7
  method.loss.lambda_smooth: {type: loguniform, lower: 0.033, upper: 0.3}   # lambda_2, paper 0.1
  method.loss.lambda_geom:   {type: loguniform, lower: 0.17, upper: 1.5}    # lambda_3, paper 0.5
  method.loss.lambda_proj:   {type: loguniform, lower: 0.17, upper: 1.5}    # lambda_4, paper 0.5
  method.optim.lr_peak:      {type: loguniform, lower: 3.0e-5, upper: 3.0e-4}  # paper 1e-4
  method.optim.warmup_steps: {type: randint, lower: 0, upper: 31}           # demo: 20 (paper 500)
  method.optim.decay_epochs: {type: randint, lower: 1, upper: 3}            # one decay at epoch 1 or 2
  method.optim.decay_factor: {type: uniform, lower: 0.2, upper: 0.8}        # paper 0.5
  method.loss.weight_g:      {type: loguniform, lower: 0.33, upper: 3.0}    # adversarial L_G, 1.0
  method.loss.weight_d:      {type: loguniform, lower: 0.33, upper: 3.0}    # adversarial L_D, 1.0

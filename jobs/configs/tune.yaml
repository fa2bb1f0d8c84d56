# The default search: DASP's loss weights, switches, adversarial weight and learning-rate schedule,
# at the small protocol's budget (64x160, batch 4, 300 steps), each config judged on 2 seeds.
# Run `dasp quickstart` (make demo) first, for the windows and the teacher's priors. Every key is
# documented in pipeline/tune/config.py (TuneConfig); override any on the command line:
#   dasp tune --config jobs/configs/tune.yaml num_samples=4 job.train.max_steps=100
# Interrupted? The same command with --resume keeps the finished trials; --report-only writes the
# report (report.md, trials.json, figures, best.yaml) of what the folder holds, training nothing.
# Cost here: about 2.3 h of the 2-core CPU for the 24 configs (docs/tuning.md).
name: demo-tune                 # folder under storage_path, and the MLflow parent run
base: demo.yaml                 # the training varied (relative to this file's folder)
job:                            # overrides of the base for every trial: the study's small protocol
  stage: dasp
  method:
    optim: {batch_size: 4, warmup_steps: 20, decay_epochs: []}
    loss: {use_proj: true, proj_normalize: false}  # the study's #8 L_proj: the raw 3D distance
  train:
    max_steps: 300
    eval_every: 50              # one Tune iteration = one evaluation (ASHA's time unit)
    checkpoint_every: 300       # at the end only (not kept: a killed trial restarts); PBT needs 100
    num_checkpoints_kept: 1
    log_every: 10
    torch_threads: 1            # 2 trials at once on 2 cores
  eval: {max_val_samples: 32, num_pictures: 0}
  tracking:
    log_checkpoints: false      # trials keep no checkpoint in MLflow; best.yaml is the result
    log_model: false
    system_metrics: false
search: optuna                  # optuna (TPE) | random (PBT takes random only)
scheduler: asha                 # asha | pbt (see pbt below)
seed: 0                         # of the search algorithm
num_samples: 24                 # configs
seeds_per_trial: 2              # every config trains on seeds 0 and 1 (the base job's seed, +1)
objective: mean                 # mean | worst | mean_plus_std over the seeds' scores
seed_score: best_and_last       # a seed's score: mean of its best and latest validation ratio
flat_penalty: 1.0               # a seed with NaN validation scores as the constant predictor
max_concurrent_trials: 2        # see docs/tuning.md for sizing it on a GPU cluster
workers_per_trial: 1            # Ray Train workers per trial (DDP ranks); 1: in the trial's process
cpus_per_worker: 1
use_gpu: false                  # true: one GPU per worker
asha:                           # early stopping on the objective (min)
  grace_period: 2               # evaluations (100 steps) before a trial can be stopped
  reduction_factor: 3           # one rung, at 100 steps: the best third trains on to 300
  max_t: 6                      # evaluations of a full trial (300 / 50)
pbt:                            # scheduler: pbt (with search: random, job.train.checkpoint_every=100)
  perturbation_interval: 2      # evaluations between exploits (100 steps)
  quantile_fraction: 0.25
  resample_probability: 0.25
storage_path: demo_runs/tune
trials_storage_path: null       # the trials' run folders; null: <storage_path>/<name>/trials
report_dir: null                # also write the report here (the committed search: docs/search)
space:                          # dotted JobConfig key -> distribution; any training key works
  # L_self (Eq. 8): the paper's lambda_1..4 = 0.7 / 0.1 / 0.5 / 0.5 inside every range; today's
  # recipe (1.0 / 0.001, L_geom off) too.
  method.loss.lambda_photo:  {type: loguniform, lower: 0.35, upper: 2.0}
  method.loss.lambda_smooth: {type: loguniform, lower: 0.0005, upper: 0.2}
  method.loss.lambda_geom:   {type: loguniform, lower: 0.1, upper: 1.5}   # live where use_geom is on
  method.loss.lambda_proj:   {type: loguniform, lower: 0.1, upper: 1.5}   # live where use_proj is on
  method.loss.use_geom:      {type: choice, values: [true, false]}        # L_geom and M_s (the paper: on)
  method.loss.use_proj:      {type: choice, values: [true, false]}        # L_proj (the paper: on)
  method.loss.proj_trains_pose: {type: choice, values: [true, false]}     # L_proj's gradient reaches the pose
  # The adversarial weight on a log scale where depth was measured to learn (at 1.0 it went flat;
  # weight_d is left at 1: Adam makes D's step nearly blind to a scale of L_D).
  method.loss.weight_g:      {type: loguniform, lower: 0.003, upper: 0.3}
  method.optim.lr_peak:      {type: loguniform, lower: 5.0e-5, upper: 3.0e-4}  # paper 1e-4
  method.optim.lr_d:         {type: loguniform, lower: 3.0e-5, upper: 3.0e-4}  # today 1e-4
  method.optim.beta1_d:      {type: uniform, lower: 0.3, upper: 0.9}           # today 0.5 (CycleGAN's)
  method.optim.warmup_steps: {type: randint, lower: 0, upper: 61}              # today 20 (paper 500)
  method.optim.decay_epochs: {type: choice, values: [[], [2], [3], [4]]}       # ~58 steps an epoch here
  method.optim.decay_factor: {type: uniform, lower: 0.2, upper: 0.8}           # paper 0.5
  method.optim.ema_decay:    {type: uniform, lower: 0.9, upper: 0.995}         # today 0.98

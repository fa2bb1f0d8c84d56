# The synthetic demo on a CPU laptop: `dasp quickstart` (`make demo`) trains every stage with this
# method tree. Its DASP is the small study's full model (#8, benchmarks/studies/small.yaml on the
# frozen recipe_small.yaml): the same tree but for the budget (tests/pipeline/test_study_fingerprint.py).
# Every key is optional: omitted keys take the defaults documented in pipeline/config.py
# and dasp/config.py. Override any key on the command line: `dasp train --config demo.yaml train.max_steps=50`.
# The recipe's deviations from the paper (marked "small protocol") were each measured by
# benchmarks/bench_learning.py on held-out validation sequences: see docs/learning.md.
name: demo-dasp            # Ray run folder and MLflow run name
stage: dasp                # day | dasp | night_baseline
seed: 0
method:
  model:
    num_layers: 18         # ResNet-18 encoders (Monodepth2)
    imagenet_weights: null # random init here; IMAGENET1K_V1 (torchvision) on a cluster, as the paper
    height: 64             # training size (multiple of 32); the paper uses 320x576 on RobotCar
    width: 160             # the synthetic demo renders at 64x160 (dasp quickstart)
    min_depth: 0.1
    max_depth: 100.0
    frame_ids: [-1, 0, 1]
    init_depth: 10.0       # small protocol: a fresh net predicts ~10 m, the metric scale the velocity term asks for
    pose_translation_scale: 1.0  # small protocol: metric translation reachable in tens of steps (Monodepth2: 0.01)
  loss:
    # Small protocol: DASP's L_self uses Monodepth2's terms and weights, plus the raw, depth-only
    # L_proj. With the paper's (0.7 / 0.1 / 0.5 / 0.5, L_geom and L_proj normalised) night depth
    # went flat from random weights for both seeds, with or without the velocity term
    # (docs/learning.md). Checked again on unseen seeds 3-5 (docs/search/README.md, 2026-12-25):
    # the paper's lambda_1/lambda_2 on the search's best were not separable from its own
    # (-0.030 [-0.079, +0.019] a constant), and no searched config beat the hand-picked trees.
    lambda_photo: 1.0      # lambda_1 (Eq. 8); the paper: 0.7
    lambda_smooth: 0.001   # lambda_2; the paper: 0.1
    lambda_geom: 0.5       # lambda_3 (off below)
    lambda_proj: 0.5       # lambda_4, the paper's
    use_geom: false        # L_geom and M_s; the paper: on
    use_proj: true         # Table III "Proj", the paper's; off, this tree is Table III #5 (docs/search/README.md)
    proj_normalize: false  # small protocol: the raw 3D distance. With the velocity term the pose is metric,
                           # and the paper's mean-normalised form drove depth to infinity (docs/study/results.md)
    proj_trains_pose: false  # small protocol: L_proj trains depth only; through the pose the raw form fell
                           # fastest by t -> 0 with depth -> 0 (docs/study/results.md)
    baseline_loss: monodepth2  # the teacher and the night baseline train Monodepth2's own loss (the paper's)
    lambda_velocity: 0.1   # small protocol: weak scale supervision from GT ego-motion (packnet-sfm's weight)
    velocity_target: vector  # small protocol: the translation vector; its length alone left seed 0 in a bad basin
    weight_g: 0.1          # small protocol: L_G weight in the G step (the paper: 1). At 1 night depth went
                           # flat. With L_proj on, 0.1 holds depth off the collapse L_proj alone drives: at
                           # 0.03 the study's #8 went flat (0.90, 0.94, 0.73 a constant) and make demo's DASP on
                           # seeds 3-5 too (0.752); without L_proj, 0.1 broke make demo on one seed of 3
                           # (docs/learning.md, "The make-demo screen"; docs/results.md)
    weight_d: 1.0          # L_D weight in the D step
    source_frame_ids: null # frames L_self warps from; null: every frame_id but 0
  discriminator:
    kind: splb             # splb (the paper's) | patch (a plain PatchGAN, Table III "SPLB x")
    stlm_temporal: difference  # Eq. 10 per frame, then x_{t+1} - x_t | axial: conv over (W, T) and (H, T)
    use_stlm: true         # Table III "STLM"
    use_aslm: true         # Table III "ASLM"
    num_frames: 3          # T (Table II)
    base_channels: 32
    spectral_norm: false   # spectral norm on D's layers (drove D to win outright and depth flat here)
  optim:
    batch_size: 8          # global batch (4 per worker on 2 workers); the paper's 8
    epochs: 50
    lr_start: 3.0e-5
    lr_peak: 1.0e-4
    warmup_steps: 20       # the paper's 500 assumes 50 long epochs
    decay_epochs: []       # the paper halves at epoch 15
    decay_factor: 0.5
    lr_d: 1.0e-4           # D's peak learning rate
    lr_d_schedule: generator  # D follows G's warm-up and decay | constant
    beta1_d: 0.5           # D's own Adam beta1 (CycleGAN's; null: beta1, 0.9): the study's lever screen
                           # (docs/study/results.md)
    ema_decay: 0.98        # small protocol: validation and the checkpoint use an EMA of the depth net's
                           # weights (a 50-step horizon); the paper: none (docs/learning.md)
    ema_warmup: true       # small protocol: the horizon grows as (1+n)/(10+n) up to ema_decay, so a
                           # 160-step run's average is not held back by its first weights
  game:                    # stabilisers of the adversarial game (dasp/game.py); none is in the paper
    fake_pool_size: 0      # history of past fakes D also judges (RNW: 50)
    r1_gamma: 0.0          # R1 penalty on the priors; 0: off
    r1_every: 4            # lazy R1 every this many D steps
    instance_noise: 0.0    # Gaussian std on the maps D sees; 0: off
    guard_gap: 0.5         # game-health guard: skip D's step while mean(d_real - d_fake) over the window > this
    guard_release: 0.2     # ... until it falls below this
    guard_window: 20       # steps in the guard's window
  augment:
    enabled: true          # Monodepth2's flips and colour jitter
data:
  windows_url: demo_runs/data/synthetic
  prior_url: demo_runs/data/priors
  reader:
    num_workers: 0         # DataLoader workers of a loader not given its own; training's are data.loader_workers (1)
    on_error: fail         # fail | skip
train:
  num_workers: 2           # Ray Train workers (DDP, gloo on CPU)
  use_gpu: false
  max_steps: 160           # DASP and the baseline (equal budget); the teacher: the quickstart's teacher_steps
  eval_every: 40
  checkpoint_every: 40
  log_every: 8
  storage_path: demo_runs/ray
eval:
  max_val_samples: 32      # validation windows scored at each evaluation (the demo's one night sequence)
  num_pictures: 3          # depth pictures logged per evaluation
tracking:
  # (no tracking_uri: $MLFLOW_TRACKING_URI where set, else sqlite:///demo_runs/mlflow.db)
  experiment: dasp-demo

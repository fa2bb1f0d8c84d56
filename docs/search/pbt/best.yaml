# Best of search 'small-pbt-2026-12-25-2': trial 31f84_00003, objective = 0.4938 (seeds [0, 1]: 0.479, 0.509).
# Train it: dasp train --config best.yaml
name: small-pbt-2026-12-25-2-best
stage: dasp
seed: 0
method:
  model:
    num_layers: 18
    imagenet_weights: null
    init_from: null
    height: 64
    width: 160
    min_depth: 0.1
    max_depth: 100.0
    frame_ids:
    - -1
    - 0
    - 1
    num_scales: 4
    depth_frames: needed
    pose_translation_scale: 1.0
    init_depth: 10.0
  loss:
    lambda_photo: 1.7828033718339298
    lambda_smooth: 0.004265545420485982
    lambda_geom: 0.470079419943365
    lambda_proj: 0.23908249391957792
    use_proj: false
    use_geom: true
    use_automask: true
    proj_normalize: false
    proj_trains_pose: false
    ssim_alpha: 0.85
    consistency_warmup_steps: 0
    lambda_velocity: 0.1
    velocity_target: vector
    baseline_loss: monodepth2
    weight_g: 0.014221444334886367
    adversarial_warmup_steps: 0
    weight_d: 1.0
    source_frame_ids: null
  discriminator:
    enabled: true
    kind: splb
    stlm_temporal: difference
    use_stlm: true
    use_aslm: true
    num_frames: 3
    base_channels: 32
    num_blocks: 4
    reduction: 2
    num_heads: 4
    spectral_norm: false
  optim:
    batch_size: 4
    epochs: 50
    lr_start: 3.0e-05
    lr_peak: 0.00010085764406959137
    warmup_steps: 43
    decay_epochs:
    - 3
    decay_factor: 0.2504092061494309
    lr_d: 0.00023302129244237983
    lr_d_schedule: generator
    beta1: 0.9
    beta2: 0.999
    beta1_d: 0.4362945561200279
    grad_clip: null
    ema_decay: 0.9791011940270727
    ema_warmup: true
  augment:
    enabled: true
    flip_probability: 0.5
    jitter_probability: 0.5
    brightness: 0.2
    contrast: 0.2
    saturation: 0.2
    hue: 0.1
  game:
    fake_pool_size: 0
    r1_gamma: 0.0
    r1_every: 4
    instance_noise: 0.0
    guard_gap: 0.5
    guard_release: 0.2
    guard_window: 20
data:
  windows_url: /work/main/benchmarks/results/study/small/prep/synthetic
  prior_url: /work/main/benchmarks/results/study/small/prep/priors
  train_split: train
  val_split: val
  test_split: test
  val_domain: null
  loader_workers: 1
  reader:
    on_error: fail
    max_skip_fraction: 0.01
    min_samples_for_fraction: 100
    shuffle_buffer: 256
    num_workers: 0
    expected_size: null
    frame_ids: null
train:
  num_workers: 1
  min_workers: null
  use_gpu: false
  cpus_per_worker: 1.0
  torch_threads: 1
  ray_log_level: WARNING
  max_steps: 300
  steps_per_epoch: null
  amp: 'off'
  memory_format: contiguous
  checkpoint_every: 100
  num_checkpoints_kept: 1
  keep_best: true
  eval_every: 50
  log_every: 10
  storage_path: /tmp/wtP/demo_runs/ray
  max_failures: 0
  resume: true
  fail_at_step: null
  fail_mode: raise
eval:
  min_depth: 0.001
  caps:
  - 40.0
  - 60.0
  batch_size: 4
  max_val_samples: 32
  num_pictures: 0
tracking:
  tracking_uri: sqlite:////work/main/demo_runs/search.db
  experiment: dasp-demo
  artifact_location: null
  log_model: false
  registered_model: null
  log_checkpoints: false
  enabled: true
  system_metrics: false
  system_metrics_interval_s: 10.0
  request_retries: 2

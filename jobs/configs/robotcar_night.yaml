# RobotCar-Night at the paper's sizes and schedule (GPU cluster). Shards from `dasp data robotcar`.
name: robotcar-dasp
stage: dasp
method:
  model:
    imagenet_weights: IMAGENET1K_V1   # torchvision's ResNet-18 ImageNet weights, as the paper and Monodepth2 (or a local .pth / s3:// URL offline)
    height: 320            # 1152x640 centre crop resized to 576x320 (RNW/STEPS)
    width: 576
  optim:
    batch_size: 8          # the paper's batch: global, 2 per worker on 4 workers
    epochs: 50
    lr_start: 3.0e-5       # warmed up linearly ...
    lr_peak: 1.0e-4        # ... to 1e-4 over 500 iterations
    warmup_steps: 500
    decay_epochs: [15]     # halved at epoch 15
    decay_factor: 0.5
data:
  windows_url: s3://my-bucket/dasp/robotcar
  prior_url: s3://my-bucket/dasp/robotcar-priors
  reader:
    num_workers: 4
train:
  num_workers: 4
  use_gpu: true
  cpus_per_worker: 8
  torch_threads: 4
  amp: bf16
  eval_every: 2000
  checkpoint_every: 2000
  log_every: 50
  max_failures: 3
  storage_path: s3://my-bucket/dasp/runs
eval:
  max_val_samples: 500
tracking:
  tracking_uri: http://mlflow.mlflow.svc:5000
  experiment: dasp-robotcar

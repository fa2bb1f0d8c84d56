# nuScenes-Night at the paper's sizes and schedule (GPU cluster). Shards from `dasp data nuscenes`.
name: nuscenes-dasp
stage: dasp
method:
  model:
    imagenet_weights: IMAGENET1K_V1   # torchvision's ResNet-18 ImageNet weights, as the paper and Monodepth2 (or a local .pth / s3:// URL offline)
    height: 384            # 1536x768 crop resized to 768x384
    width: 768
  optim:
    batch_size: 8          # the paper's batch: global, 2 per worker on 4 workers
    epochs: 50
    warmup_steps: 500
    decay_epochs: [15]
data:
  windows_url: s3://my-bucket/dasp/nuscenes
  prior_url: s3://my-bucket/dasp/nuscenes-priors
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
  experiment: dasp-nuscenes

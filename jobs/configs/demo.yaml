# The synthetic demo on a CPU laptop (what `dasp quickstart` runs per stage, spelled out).
# Every key is optional: omitted keys take the defaults documented in pipeline/config.py
# and dasp/config.py. Override any key on the command line: `dasp train --config demo.yaml train.max_steps=50`.
name: demo-dasp            # Ray run folder and MLflow run name
stage: dasp                # day | dasp | night_baseline
seed: 0
method:
  model:
    num_layers: 18         # ResNet-18 encoders (Monodepth2)
    imagenet_weights: null # local torchvision weights file, or null for random init
    height: 64             # training size (multiple of 32); the paper uses 320x576 on RobotCar
    width: 192
    min_depth: 0.1
    max_depth: 100.0
    frame_ids: [-1, 0, 1]
  loss:
    lambda_photo: 0.7      # lambda_1 (Eq. 6)
    lambda_smooth: 0.1     # lambda_2
    lambda_geom: 0.5       # lambda_3
    lambda_proj: 0.5       # lambda_4
    use_proj: true         # Table III "Proj"
    weight_g: 1.0          # L_G weight in the G step
    weight_d: 1.0          # L_D weight in the D step
  discriminator:
    use_stlm: true         # Table III "STLM"
    use_aslm: true         # Table III "ASLM"
    num_frames: 3          # T (Table II)
    base_channels: 32
  optim:
    batch_size: 4
    epochs: 50
    lr_start: 3.0e-5
    lr_peak: 1.0e-4
    warmup_steps: 20       # the paper's 500 assumes 50 long epochs
    decay_epochs: []       # the paper halves at epoch 15
    decay_factor: 0.5
data:
  windows_url: demo_runs/data/synthetic
  prior_url: demo_runs/data/priors
  reader:
    num_workers: 0         # DataLoader workers per rank (0: decode in the training process)
    on_error: fail         # fail | skip
train:
  num_workers: 2           # Ray Train workers (DDP, gloo on CPU)
  use_gpu: false
  max_steps: 150
  eval_every: 50
  checkpoint_every: 50
  log_every: 10
  storage_path: demo_runs/ray
tracking:
  tracking_uri: sqlite:///demo_runs/mlflow.db
  experiment: dasp-demo

# The paper's protocol, for a GPU Ray cluster: 320x576 (RobotCar's run size), batch 8,
# Adam 3e-5 -> 1e-4 warm-up over 500 iterations, halved at epoch 15, 50 epochs
# (steps: null = method.optim.epochs epochs of the night training split).
# The rows go to the cluster through `dasp submit` (runner.kind: submit): the study writes one
# job YAML per row x seed and <output>/submit.sh; with runner.execute=true it also runs them
# (--follow) and reads each row's test metrics back from MLflow by run name.
# The data, teacher and priors are made on the cluster beforehand, e.g.
#   dasp submit data    --config jobs/configs/data.yaml --out s3://dasp/synthetic-320x576
#   dasp submit day     --config jobs/configs/robotcar_night.yaml data.windows_url=s3://dasp/synthetic-320x576 ...
#                                                                  # the day teacher (prints "final checkpoint: ...")
#   dasp submit teacher --config jobs/configs/teacher.yaml ...     # its priors
# and named below (edit the URLs to your buckets). Issue 9's GPU check runs only the
# night_baseline and full rows (`rows` can be cut on the command line by editing a copy).
name: paper
description: Paper protocol (320x576, batch 8, 50 epochs) on a GPU Ray cluster via dasp submit.
base: ../../jobs/configs/robotcar_night.yaml
base_overrides:
  method:
    model: {height: 320, width: 576}  # the rows' size, and the synthetic data's
    optim: {batch_size: 8, epochs: 50, lr_start: 3.0e-5, lr_peak: 1.0e-4, warmup_steps: 500,
            decay_epochs: [15], decay_factor: 0.5}
  train: {num_workers: 1, use_gpu: true, amp: bf16,
          max_steps: null, eval_every: 1000, checkpoint_every: 1000, log_every: 10}  # max_steps null: the epochs
  eval: {max_val_samples: 256, num_pictures: 4}
seeds: [0, 1, 2]
output: benchmarks/results/study/paper
tracking_uri: http://mlflow:5000
data:
  windows_url: s3://dasp/synthetic-320x576
  prior_url: s3://dasp/synthetic-320x576-priors
  teacher_checkpoint: s3://dasp/teacher-320x576/checkpoint.pt
runner:
  kind: submit
  address: http://ray-head:8265
  submit_args: [--mlflow-uri, "http://mlflow:5000"]
  execute: false
rows:
  - {name: teacher, kind: teacher, label: day teacher on night, table1: Day teacher on night}
  - {name: night_baseline, label: night-only Monodepth2, table1: Monodepth2 (night-only),
     overrides: {stage: night_baseline, method: {loss: {use_proj: false, use_geom: false}}}}
  - {name: p2_proj_only, label: "#2 Proj, plain D", table3: 2,
     overrides: {stage: dasp, method: {loss: {use_proj: true}, discriminator: {kind: patch}}}}
  - {name: p5_splb_only, label: "#5 SPLB only", table3: 5,
     overrides: {stage: dasp, method: {loss: {use_proj: false}}}}
  - {name: p8_full, label: "#8 full DASP", table1: "DASP (ours, full)", table2: true, table3: 8,
     overrides: {stage: dasp, method: {loss: {use_proj: true}, discriminator: {num_frames: 3}}}}
  - {name: t1, label: "T=1", table2: true, overrides: {stage: dasp, method: {discriminator: {num_frames: 1}}}}

# Table II of the paper: the number of prior frames T = 1, 2, 3, 5 seen by the discriminator,
# on the small protocol's frozen recipe (recipe_small.yaml, as small.yaml; its full-DASP #8 row's
# raw, depth-only L_proj). T=5 needs 5-frame windows, so every row trains on [-2..2] windows (the
# synthetic data and priors are rendered with 5-frame windows), while L_self warps from [-1, 1]
# only in every row (loss.source_frame_ids): the self-supervision is the same, and only T
# changes. A study of its own (its data differ from small.yaml's 3-frame windows); its report
# goes to docs/study/table2/.
name: table2
description: Table II (T = 1, 2, 3, 5) on the synthetic benchmark, small CPU sizes, 5-frame windows.
base: recipe_small.yaml
base_overrides:
  stage: dasp
  method:
    model: {height: 64, width: 160, frame_ids: [-2, -1, 0, 1, 2]}
    optim: {batch_size: 4, warmup_steps: 20, decay_epochs: []}
    loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false, source_frame_ids: [-1, 1]}
    discriminator: {use_stlm: true, use_aslm: true}
  train: {max_steps: 300, eval_every: 50, checkpoint_every: 300, log_every: 10}  # every row's budget
  eval: {max_val_samples: 32, num_pictures: 3}
  tracking: {log_model: false, system_metrics: false}  # 2 processes share one sqlite store
seeds: [0, 1, 2]
output: benchmarks/results/study/table2
data:
  synthetic: {frame_ids: [-2, -1, 0, 1, 2], frames_per_sequence: 60, num_train_day_sequences: 4,
              num_train_night_sequences: 4, num_val_sequences: 1, num_test_sequences: 2}
  teacher_steps: 300
  teacher_overrides: {method: {model: {frame_ids: [-1, 0, 1]}}}
runner: {kind: local, parallel: 2, torch_threads: 1}
rows:
  - {name: t1, label: "T=1", table2: true, overrides: {method: {discriminator: {num_frames: 1}}}}
  - {name: t2, label: "T=2", table2: true, overrides: {method: {discriminator: {num_frames: 2}}}}
  - {name: t3, label: "T=3", table2: true, overrides: {method: {discriminator: {num_frames: 3}}}}
  - {name: t5, label: "T=5", table2: true, overrides: {method: {discriminator: {num_frames: 5}}}}

# Table II's claim (T = 3 is best), one line per rival, judged in tables.md's verdict table
# (pipeline/study/verdicts.py); paper_*: abs_rel@60 on RobotCar-night.
claims:
  - {claim: "T = 3 beats T = 1", better: t3, worse: t1, source: "Table II Frame(3) vs Frame(1)", paper_better: 0.164, paper_worse: 0.179}
  - {claim: "T = 3 beats T = 2", better: t3, worse: t2, source: "Table II Frame(3) vs Frame(2)", paper_better: 0.164, paper_worse: 0.170}
  - {claim: "T = 3 beats T = 5", better: t3, worse: t5, source: "Table II Frame(3) vs Frame(5)", paper_better: 0.164, paper_worse: 0.168}

# Table III of the paper: the Proj / STLM / ASLM switch grid, rows #1-#8 (60 m).
# Rows #1 and #2 have neither STLM nor ASLM: "SPLB x" keeps the adversarial branch with a plain
# PatchGAN discriminator (discriminator.kind: patch), as the paper's #1 (0.178 at 60 m) sits
# next to RNW (0.185, a PatchGAN-style discriminator) and far from Monodepth2 (0.580).
# Rows #3-#8 use SPLB. The night-only row without any discriminator is its own row (none).
# Sizes are the small CPU protocol's; for a GPU cluster combine with paper.yaml's keys, e.g.
#   dasp study --config benchmarks/studies/table3.yaml base_overrides.method.model.height=320 \
#     base_overrides.method.model.width=576 base_overrides.train.max_steps=null \
#     runner.kind=submit 'base=../../jobs/configs/robotcar_night.yaml'
name: table3
description: Table III ablation (Proj, STLM, ASLM) on the synthetic benchmark, small CPU sizes.
base: ../../jobs/configs/demo.yaml
base_overrides:
  method:
    model: {height: 64, width: 192}  # the rows' size, and the synthetic data's
    optim: {batch_size: 4, warmup_steps: 20, decay_epochs: []}
    discriminator: {num_frames: 3}
  train: {max_steps: 300, eval_every: 50, checkpoint_every: 300, log_every: 10}  # every row's budget
  eval: {max_val_samples: 32, num_pictures: 3}
  tracking: {log_model: false}
seeds: [0, 1]
output: benchmarks/results/study/table3
data:
  synthetic: {frames_per_sequence: 60, num_train_day_sequences: 4, num_train_night_sequences: 4,
              num_val_sequences: 1, num_test_sequences: 2}
  teacher_steps: 300
runner: {kind: local, parallel: 2, torch_threads: 1}
rows:
  - {name: none, label: "night only, no discriminator",
     overrides: {stage: night_baseline, method: {loss: {baseline_loss: dasp, use_proj: false}}}}
  - {name: p1, label: "#1 plain D", table3: 1,
     overrides: {stage: dasp, method: {loss: {use_proj: false}, discriminator: {kind: patch}}}}
  - {name: p2, label: "#2 Proj, plain D", table3: 2,
     overrides: {stage: dasp, method: {loss: {use_proj: true}, discriminator: {kind: patch}}}}
  - {name: p3, label: "#3 STLM", table3: 3,
     overrides: {stage: dasp, method: {loss: {use_proj: false}, discriminator: {use_stlm: true, use_aslm: false}}}}
  - {name: p4, label: "#4 ASLM", table3: 4,
     overrides: {stage: dasp, method: {loss: {use_proj: false}, discriminator: {use_stlm: false, use_aslm: true}}}}
  - {name: p5, label: "#5 STLM+ASLM", table3: 5,
     overrides: {stage: dasp, method: {loss: {use_proj: false}, discriminator: {use_stlm: true, use_aslm: true}}}}
  - {name: p6, label: "#6 Proj+STLM", table3: 6,
     overrides: {stage: dasp, method: {loss: {use_proj: true}, discriminator: {use_stlm: true, use_aslm: false}}}}
  - {name: p7, label: "#7 Proj+ASLM", table3: 7,
     overrides: {stage: dasp, method: {loss: {use_proj: true}, discriminator: {use_stlm: false, use_aslm: true}}}}
  - {name: p8, label: "#8 full", table3: 8, table1: "DASP (ours, full)",
     overrides: {stage: dasp, method: {loss: {use_proj: true}, discriminator: {use_stlm: true, use_aslm: true}}}}

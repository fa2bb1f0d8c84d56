# Lever screen, round 3: weight_g 0.03 on top of D's Adam beta1 0.5, on #8 (full DASP, T=3).
# In `make demo` (docs/learning.md "The make-demo screen") seed 1 of beta1 0.5 collapsed to
# min_depth after step 56, as #8 at beta1 0.5 did on seed 1 here (validation 0.49 at step 150,
# then 0.98-1.00, D's gap 0.93); the same demo seed at weight_g 0.03 improved at every
# evaluation. This round asks whether the lower weight keeps #8's gain on the study's seeds.
# Same protocol, base, sizes and day teacher as small.yaml and small_beta1d.yaml, so its rows
# are compared seed by seed with theirs (docs/study/results.md); the teacher is re-trained and
# checked bit for bit against the committed teacher row (test abs_rel@60 0.42343971626).
#   dasp study --config benchmarks/studies/small_wg003.yaml
name: small
description: >-
  Lever screen round 3: weight_g 0.03 with D's beta1 0.5 on #8, on small.yaml's day teacher.
base: recipe_small.yaml
base_overrides:
  method:
    model: {height: 64, width: 160}  # the rows' size, and the synthetic data's
    # The recipe this round ran on, demo.yaml before 2026-12-22 (benchmarks/demo_screen/beta09.yaml):
    loss: {weight_g: 0.1}
    optim: {batch_size: 4, warmup_steps: 20, decay_epochs: [], beta1_d: null}
  train: {max_steps: 300, eval_every: 50, checkpoint_every: 300, log_every: 10}  # every row's budget
  eval: {max_val_samples: 32, num_pictures: 3}
  tracking: {log_model: false, system_metrics: false}  # 2 processes share one sqlite store
seeds: [0, 1, 2]
output: benchmarks/results/study/small
data:
  synthetic:
    frames_per_sequence: 60
    num_train_day_sequences: 4
    num_train_night_sequences: 4
    num_val_sequences: 1
    num_test_sequences: 2
    num_test_day_sequences: 2
    num_workers: 2
  teacher_steps: 300
  teacher_overrides:
    method: {optim: {ema_decay: null}}
runner: {kind: local, parallel: 2, torch_threads: 1}
grid: {num_frames: 4, stride: 23}
rows:
  - name: teacher
    label: day teacher
    kind: teacher
    table1: Day teacher (Monodepth2-style, day only) on night
  - name: p8_beta1d05_wg003
    label: "#8 full DASP (T=3), D's beta1 0.5, weight_g 0.03"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false, weight_g: 0.03}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}, optim: {beta1_d: 0.5}}
    table1: DASP (ours, full; D's beta1 0.5, weight_g 0.03)
    table2: true
    table3: 8

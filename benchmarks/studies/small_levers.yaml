# A lever screen on full DASP (#8), one lever at a time, on the small protocol of small.yaml
# (same base, sizes, steps, seeds and output folder, so finished rows are reused):
#   p8_full_b    #8 as in small.yaml, re-run beside the levers
#   p8_beta1d05  D's own Adam beta1 0.5 (optim.beta1_d; null = G's 0.9)
#   p8_noise01   instance noise 0.1 on D's inputs (game.instance_noise)
# Compare the levers with p8_full_b only, never with small.yaml's p8_full: a day teacher re-trained
# on another CPU is not bit-identical (its step-10 velocity loss 0.1953 against 0.1956), and the
# DASP rows move with their teacher's priors. The 2026-12-22 run and what it showed are in
# docs/study/results.md ("Lever screen"); its log and rows are in benchmarks/results/study_logs/.
#   dasp study --config benchmarks/studies/small_levers.yaml
name: small
description: >-
  Lever screen on #8 (D's Adam beta1 0.5, instance noise 0.1) beside #8 re-run, on one day
  teacher; it also completes seed 2 of T=1 and of the two controls.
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
  - name: night_baseline
    label: night-only Monodepth2
    overrides:
      stage: night_baseline
      method: {loss: {use_proj: false, use_geom: false}}
    table1: Monodepth2 (night-only)
  - name: p8_full_b
    label: "#8 full DASP, re-run beside the levers"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}}
  - name: p8_beta1d05
    label: "#8, D's Adam beta1 0.5"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}, optim: {beta1_d: 0.5}}
  - name: p8_noise01
    label: "#8, instance noise 0.1"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}, game: {instance_noise: 0.1}}
  - name: t1
    label: full DASP, T=1
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {num_frames: 1}}
    table2: true
  - name: ctl_no_gan
    label: "#5, D trained but weight_g 0"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false, weight_g: 0.0}}
  - name: ctl_baseline_all_frames
    label: night-only, depth on every frame
    overrides:
      stage: night_baseline
      method: {model: {depth_frames: all}, loss: {use_proj: false, use_geom: false}}

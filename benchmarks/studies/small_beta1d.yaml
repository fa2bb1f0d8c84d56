# Lever screen, round 2: D's Adam beta1 0.5 (optim.beta1_d), the lever that round 1
# (small_levers.yaml) chose on validation, carried to #1, #5, #8 and T=1 on the day teacher of
# small.yaml, so that #8's gains and T=3 over T=1 are judged on one recipe and one teacher.
# Round 1 ran on a re-trained teacher that was not bit-identical (step-10 velocity 0.1953); this
# run's teacher logs small.log's losses and validations exactly, so small.yaml's finished rows
# as they were then (beta1 0.9, weight_g 0.1, pinned below since demo.yaml moved on) were reused
# by fingerprint (same name, base, sizes, steps, seeds and output folder):
#   night_baseline, p1_patch, p2_proj_only, p5_splb_only, p8_full, t1, and the two controls.
# New here: p8_beta1d05, p5_beta1d05, p1_beta1d05, t1_beta1d05, then seed 2 of t1 and the controls.
# ctl_no_gan needs no beta1 0.5 twin: with weight_g 0 no gradient reaches G from D.
#   dasp study --config benchmarks/studies/small_beta1d.yaml
name: small
description: >-
  Lever screen round 2: D's Adam beta1 0.5 on #1, #5, #8 and T=1, beside #8 at beta1 0.9, the
  night-only baseline and the two controls, on one day teacher.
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
  - name: p1_patch
    label: "#1 plain D"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {kind: patch}}
  - name: p5_splb_only
    label: "#5 SPLB only"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {use_stlm: true, use_aslm: true}}
  - name: p8_full
    label: "#8 full DASP (T=3)"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}}
  - name: p8_beta1d05
    label: "#8 full DASP (T=3), D's beta1 0.5"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}, optim: {beta1_d: 0.5}}
    table1: DASP (ours, full; D's beta1 0.5)
    table2: true
    table3: 8
  - name: p5_beta1d05
    label: "#5 SPLB only, D's beta1 0.5"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {use_stlm: true, use_aslm: true}, optim: {beta1_d: 0.5}}
    table3: 5
  - name: p1_beta1d05
    label: "#1 plain D, D's beta1 0.5"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {kind: patch}, optim: {beta1_d: 0.5}}
    table3: 1
  - name: t1_beta1d05
    label: "full DASP, T=1, D's beta1 0.5"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {num_frames: 1}, optim: {beta1_d: 0.5}}
    table2: true
  - name: p2_proj_only
    label: "#2 Proj, plain D"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {kind: patch}}
  - name: t1
    label: full DASP, T=1
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {num_frames: 1}}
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

# The "small" protocol, sized for the 2-core CPU dev machine: 64x160, batch 4, ResNet-18 from
# random weights, 300 steps per row, in-process runs with 1 torch thread each, 2 at a time
# (about 2 h of wall time for every row x 3 seeds). The recipe is recipe_small.yaml: the demo's
# of 2026-12-22 (chosen on validation by benchmarks/bench_learning.py at this size,
# docs/learning.md) with weight_g 0.1, frozen there so that the committed rows keep their
# results when jobs/configs/demo.yaml changes. The committed report (docs/study/) is this file's
# 2026-12-22 run.
# L_proj (rows #2, #8, T=1) is the raw 3D distance that trains depth only here
# (loss.proj_normalize: false, loss.proj_trains_pose: false). With the velocity term the pose is
# metric: the mean-normalised L_proj then favours infinite depth (its residual stays ~|t| while
# the mean grows), and through the pose the raw one falls fastest by t -> 0 with depth -> 0.
# Both drove the L_proj rows flat in first runs (docs/study/results.md).
# Rows: the day teacher (trained once, evaluated on day and night), the night-only Monodepth2
# baseline, two controls (the baseline with depth on every frame, as DASP's step runs it, and
# DASP with D trained but no adversarial gradient to G), Table III #1/#2 with a plain PatchGAN discriminator (the paper's "SPLB x"), #5
# (SPLB only), #8 (full DASP, T=3) and T=1. The other reading of STLM's Eq. 10
# (discriminator.stlm_temporal: axial) collapsed on both seeds of the 2026-12-15 run and is left
# out of the 3-seed run for its 27 min (docs/study/results.md).
#   dasp study --config benchmarks/studies/small.yaml            # reuses finished rows
#   dasp study --config benchmarks/studies/small.yaml base_overrides.train.max_steps=40   # any StudyConfig key
name: small
description: >-
  Small protocol: synthetic day/night benchmark at 64x160, ResNet-18 from scratch, batch 4,
  300 steps for every trained row, in-process on a 2-core CPU (1 torch thread a run, 2 runs at once).
base: recipe_small.yaml
base_overrides:
  method:
    model: {height: 64, width: 160}  # the rows' size, and the synthetic data's
    optim: {batch_size: 4, warmup_steps: 20, decay_epochs: []}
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
  teacher_overrides:       # as the quickstart: the still-improving teacher trains without the EMA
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
    seeds: [0, 1, 2, 3, 4]   # 5 seeds: the rows whose claims hinge on a spread
    overrides:
      stage: night_baseline
      method: {loss: {use_proj: false, use_geom: false}}
    table1: Monodepth2 (night-only)
  - name: ctl_baseline_all_frames
    label: night-only, depth on every frame
    overrides:
      stage: night_baseline
      method: {model: {depth_frames: all}, loss: {use_proj: false, use_geom: false}}
  - name: ctl_no_gan
    label: "#5, D trained but weight_g 0"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false, weight_g: 0.0}}
  - name: p1_patch
    label: "#1 plain D"
    seeds: [0, 1, 2, 3, 4]
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {kind: patch}}
    table3: 1
  - name: p2_proj_only
    label: "#2 Proj, plain D"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {kind: patch}}
    table3: 2
  - name: p5_splb_only
    label: "#5 SPLB only"
    seeds: [0, 1, 2, 3, 4]
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {use_stlm: true, use_aslm: true}}
    table3: 5
  - name: p8_full
    label: "#8 full DASP (T=3)"
    seeds: [0, 1, 2, 3, 4]
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}}
    table1: DASP (ours, full)
    table2: true
    table3: 8
  - name: t1
    label: full DASP, T=1
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {num_frames: 1}}
    table2: true
  # Table III's rows that had not run (2026-12-24): STLM or ASLM alone, without and with L_proj
  # (the raw, depth-only L_proj of #2 and #8).
  - name: p3_stlm_only
    label: "#3 STLM only"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {use_stlm: true, use_aslm: false}}
    table3: 3
  - name: p4_aslm_only
    label: "#4 ASLM only"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false}, discriminator: {use_stlm: false, use_aslm: true}}
    table3: 4
  - name: p6_proj_stlm
    label: "#6 Proj + STLM"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: false}}
    table3: 6
  - name: p7_proj_aslm
    label: "#7 Proj + ASLM"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: false, use_aslm: true}}
    table3: 7
  # The stand-in for the paper's ImageNet start (not downloadable here): the whole depth and
  # pose nets start from the study's day teacher. Never compared with the random-init rows.
  - name: init_baseline
    label: night-only, from the day teacher
    overrides:
      stage: night_baseline
      method: {model: {init_from: teacher}, loss: {use_proj: false, use_geom: false}}
  - name: init_p8_full
    label: "#8 full DASP, from the day teacher"
    overrides:
      stage: dasp
      method: {model: {init_from: teacher}, loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}}

# The paper's claims as row pairs, each judged in tables.md's verdict table on the seeds both
# rows ran (pipeline/study/verdicts.py). paper_*: abs_rel@60 on RobotCar-night, Table III
# (Table II for T, Table I's Monodepth2 row for the baseline).
claims:
  - {claim: "The full model is best", better: p8_full, worse: p6_proj_stlm, source: "Table III #8 vs #6", paper_better: 0.164, paper_worse: 0.167}
  - {claim: "The full model is best", better: p8_full, worse: p7_proj_aslm, source: "Table III #8 vs #7", paper_better: 0.164, paper_worse: 0.168}
  - {claim: "Proj helps with SPLB", better: p8_full, worse: p5_splb_only, source: "Table III #8 vs #5", paper_better: 0.164, paper_worse: 0.168}
  - {claim: "Proj helps without SPLB", better: p2_proj_only, worse: p1_patch, source: "Table III #2 vs #1", paper_better: 0.176, paper_worse: 0.178}
  - {claim: "SPLB helps without Proj", better: p5_splb_only, worse: p1_patch, source: "Table III #5 vs #1", paper_better: 0.168, paper_worse: 0.178}
  - {claim: "STLM helps", better: p3_stlm_only, worse: p1_patch, source: "Table III #3 vs #1", paper_better: 0.172, paper_worse: 0.178}
  - {claim: "STLM helps beside ASLM", better: p5_splb_only, worse: p4_aslm_only, source: "Table III #5 vs #4", paper_better: 0.168, paper_worse: 0.173}
  - {claim: "ASLM helps", better: p4_aslm_only, worse: p1_patch, source: "Table III #4 vs #1", paper_better: 0.173, paper_worse: 0.178}
  - {claim: "ASLM helps beside STLM", better: p5_splb_only, worse: p3_stlm_only, source: "Table III #5 vs #3", paper_better: 0.168, paper_worse: 0.172}
  - {claim: "T = 3 beats T = 1", better: p8_full, worse: t1, source: "Table II Frame(3) vs Frame(1)", paper_better: 0.164, paper_worse: 0.179}
  - {claim: "The adversarial day prior is what helps", better: p5_splb_only, worse: ctl_no_gan, source: "the control: #5 without its GAN term"}
  - {claim: "DASP beats night-only Monodepth2", better: p8_full, worse: night_baseline, source: "Table I, 60 m", paper_better: 0.164, paper_worse: 0.580}
  - {claim: "DASP beats night-only Monodepth2, both from the day teacher", better: init_p8_full, worse: init_baseline, source: "the ImageNet stand-in (init_from)"}

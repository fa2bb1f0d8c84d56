# The search's verification (docs/search/README.md): on seeds the search never saw (3, 4, 5), the
# search's winner beside today's two DASP recipes, on the small study's data and protocol, night
# test split, each run at its best checkpoint on validation and at its final one. A search row's
# overrides are that trial's sampled values (docs/search/trials.json, full precision) plus the
# search's own job overrides (jobs/configs/tune.yaml: the raw L_proj, proj_normalize false), on
# this file's base: recipe_small.yaml's method tree is demo.yaml's (the search's base) but for
# weight_g, which every row sets.
#   dasp study --config benchmarks/studies/search_verify.yaml
name: search_verify
description: >-
  The search's winner against today's make-demo DASP recipe and the study's #8, on seeds 3-5,
  small protocol (64x160, 300 steps), the small study's data and day teacher.
base: recipe_small.yaml
base_overrides:
  method:
    model: {height: 64, width: 160}
    optim: {batch_size: 4, warmup_steps: 20, decay_epochs: []}
  train: {max_steps: 300, eval_every: 50, checkpoint_every: 300, log_every: 10}
  eval: {max_val_samples: 32, num_pictures: 3}
  tracking: {log_model: false, system_metrics: false}
seeds: [3, 4, 5]
output: benchmarks/results/study/search_verify
data:   # the small study's data, teacher and priors (made by dasp study --config small.yaml)
  windows_url: benchmarks/results/study/small/prep/synthetic
  prior_url: benchmarks/results/study/small/prep/priors
  teacher_checkpoint: benchmarks/results/study/small/prep/teacher/checkpoint.pt
runner: {kind: local, parallel: 2, torch_threads: 1}
rows:
  - name: search_winner
    label: "the search's best, b8a2c376 (0.497 on validation, seeds 0/1)"
    overrides:
      stage: dasp
      method:
        loss: {lambda_photo: 0.4453149555798768, lambda_smooth: 0.0016236376095875764, lambda_geom: 0.2714278772369752, lambda_proj: 0.9237681009837079, use_geom: false, use_proj: false, proj_trains_pose: false, weight_g: 0.048619702176111536, proj_normalize: false}
        optim: {lr_peak: 0.00018803075202807097, lr_d: 3.283288510965958e-05, beta1_d: 0.4696841775458458, warmup_steps: 7, decay_epochs: [4], decay_factor: 0.23848849780927062, ema_decay: 0.9657848513401519}
  - name: demo_dasp
    label: "make demo's DASP (weight_g 0.03, no L_proj)"
    overrides:
      stage: dasp
      method: {loss: {use_proj: false, weight_g: 0.03}}
  - name: p8_full
    label: "the study's #8 (weight_g 0.1, raw L_proj)"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}}
  - name: night_baseline
    label: night-only Monodepth2
    overrides:
      stage: night_baseline
      method: {loss: {use_proj: false, use_geom: false}}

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
  - name: search_best_geom
    label: "the search's best with L_geom on, c5848038 (0.511; L_proj on, not training the pose)"
    overrides:
      stage: dasp
      method:
        loss: {lambda_photo: 1.2492320703264561, lambda_smooth: 0.0013981723870640057, lambda_geom: 0.41000258813417045, lambda_proj: 0.11585277294456181, use_geom: true, use_proj: true, proj_trains_pose: false, weight_g: 0.07690419996784649, proj_normalize: false}
        optim: {lr_peak: 5.293531565820122e-05, lr_d: 4.383443480729286e-05, beta1_d: 0.6728870408998582, warmup_steps: 35, decay_epochs: [2], decay_factor: 0.5539459858127427, ema_decay: 0.9693615928040931}
  - name: search_best_pose
    # b258b3c0 (0.545) had proj_trains_pose on with L_proj off, where the switch does nothing
    label: "the search's best with L_proj training the pose, 98b66a34 (0.655)"
    overrides:
      stage: dasp
      method:
        loss: {lambda_photo: 1.4092909742945428, lambda_smooth: 0.007939021712063546, lambda_geom: 0.8278917248927549, lambda_proj: 0.1377531435893166, use_geom: true, use_proj: true, proj_trains_pose: true, weight_g: 0.10606903887446431, proj_normalize: false}
        optim: {lr_peak: 0.00011322020990556347, lr_d: 0.00011105936949921921, beta1_d: 0.3112738802618131, warmup_steps: 37, decay_epochs: [3], decay_factor: 0.41570474034427163, ema_decay: 0.9415180356109375}
  - name: winner_paper_l12
    # no trial sampled lambda_2 near the paper's 0.1 (the largest: 0.036), so the winner is re-run there
    label: "the winner at the paper's lambda_1 0.7, lambda_2 0.1"
    overrides:
      stage: dasp
      method:
        loss: {lambda_photo: 0.7, lambda_smooth: 0.1, lambda_geom: 0.2714278772369752, lambda_proj: 0.9237681009837079, use_geom: false, use_proj: false, proj_trains_pose: false, weight_g: 0.048619702176111536, proj_normalize: false}
        optim: {lr_peak: 0.00018803075202807097, lr_d: 3.283288510965958e-05, beta1_d: 0.4696841775458458, warmup_steps: 7, decay_epochs: [4], decay_factor: 0.23848849780927062, ema_decay: 0.9657848513401519}
  - name: demo_dasp_proj
    # the one-recipe candidate: make demo's tree with the study's #8 switch (the raw, depth-only L_proj)
    label: "make demo's DASP with #8's raw L_proj on (weight_g 0.03)"
    overrides:
      stage: dasp
      method: {loss: {use_proj: true, proj_normalize: false, proj_trains_pose: false, weight_g: 0.03}, discriminator: {use_stlm: true, use_aslm: true, num_frames: 3}}
# The search's questions as row pairs (tables.md's verdict table, on the seeds both rows ran).
claims:
  - {claim: "The search's winner beats make demo's DASP", better: search_winner, worse: demo_dasp, source: "issue: the search finds the recipe"}
  - {claim: "The search's winner beats the study's #8", better: search_winner, worse: p8_full, source: "issue: the search finds the recipe"}
  - {claim: "The search's winner beats night-only Monodepth2", better: search_winner, worse: night_baseline, source: "Table I, 60 m", paper_better: 0.164, paper_worse: 0.580}
  - {claim: "make demo's DASP beats night-only Monodepth2", better: demo_dasp, worse: night_baseline, source: "Table I, 60 m", paper_better: 0.164, paper_worse: 0.580}
  - {claim: "The study's #8 beats night-only Monodepth2", better: p8_full, worse: night_baseline, source: "Table I, 60 m", paper_better: 0.164, paper_worse: 0.580}
  - {claim: "L_geom and L_proj on (the search's best so) cost the winner", better: search_winner, worse: search_best_geom, source: "the paper's L_self, Eq. 8"}
  - {claim: "L_proj training the pose costs the winner", better: search_winner, worse: search_best_pose, source: "the paper's L_self, Eq. 8"}
  - {claim: "The paper's lambda_1/lambda_2 cost the winner", better: search_winner, worse: winner_paper_l12, source: "the paper's L_self, Eq. 8"}
  - {claim: "The raw L_proj helps make demo's DASP (Proj with SPLB, on the demo's tree)", better: demo_dasp_proj, worse: demo_dasp, source: "Table III, #8 against #5"}

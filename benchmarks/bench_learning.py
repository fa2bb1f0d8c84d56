"""Does training learn? Held-out abs_rel@60 as a ratio to a constant-depth predictor.

Trains the project's own ``dasp.step.training_step`` in one process on synthetic sequences
rendered in memory, and scores held-out sequences rendered with seeds that no config in the
project uses (``VAL_SEED`` to choose a recipe, ``TEST_SEED`` for the final report only).
Every figure is reported as ``abs_rel@60 / abs_rel@60 of a constant predictor`` on the same
frames (median scaling makes the constant's score the spread of GT around its median), beside
the health signals of ``dasp.health``.

    python benchmarks/bench_learning.py --recipes teacher --seeds 0 1 --steps 300
    python benchmarks/bench_learning.py --list

Writes ``benchmarks/results/bench_learning[_TAG].json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine  # noqa: E402
from dasp import health  # noqa: E402
from dasp.augment import augment_windows  # noqa: E402
from dasp.config import MONODEPTH2_LOSS, MethodConfig  # noqa: E402
from dasp.game import Game  # noqa: E402
from dasp.geometry import disp_to_depth, relative_poses  # noqa: E402
from dasp.metrics import compute_depth_metrics  # noqa: E402
from dasp.schedule import make_discriminator_scheduler, make_scheduler  # noqa: E402
from dasp.step import build_ema, build_models, build_optimizers, temporal_indices, training_step  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
CACHE = Path(__file__).resolve().parent / ".cache"
TRAIN_SEED = 0  # the demo's and quickstart's world seed
VAL_SEED = 7_301  # choosing recipes
TEST_SEED = 9_173  # the final report only; no config in the project renders with it

# Recipes: overrides of MethodConfig (dotted keys), on top of BASE.
BASE = {"model.height": 64, "model.width": 160, "optim.batch_size": 4, "optim.warmup_steps": 20,
        "optim.decay_epochs": []}
MD2 = {f"loss.{k}": v for k, v in MONODEPTH2_LOSS.items()}
def dasp_recipe(lself: dict) -> dict:
    """A DASP recipe: the adversarial branch on, with the given L_self overrides."""
    return lself | {"discriminator.enabled": True, "discriminator.base_channels": 32}


VEL = {"loss.lambda_velocity": 0.1, "loss.velocity_target": "vector", "model.init_depth": 10.0,
       "model.pose_translation_scale": 1.0}
G01 = dasp_recipe(MD2 | VEL | {"loss.weight_g": 0.1})
# L_proj as the small study's rows #2, #8 and T=1 have it: the raw distance, training depth only.
PROJ = {"loss.use_proj": True, "loss.proj_normalize": False, "loss.proj_trains_pose": False}
RECIPES: dict[str, dict] = {
    "paper": {},
    "md2": MD2,
    "md2_vel": MD2 | {"loss.lambda_velocity": 0.1},
    "md2_vel_init": MD2 | {"loss.lambda_velocity": 0.1, "model.init_depth": 10.0},
    "md2_vel_init_lr3": MD2 | {"loss.lambda_velocity": 0.1, "model.init_depth": 10.0,
                               "optim.lr_peak": 3e-4, "optim.lr_start": 1e-4},
    "md2_vel_lr3": MD2 | {"loss.lambda_velocity": 0.1, "optim.lr_peak": 3e-4, "optim.lr_start": 1e-4},
    "md2_lr3": MD2 | {"optim.lr_peak": 3e-4, "optim.lr_start": 1e-4},
    "md2_tvec": MD2 | {"loss.lambda_velocity": 0.1, "loss.velocity_target": "vector"},
    "md2_tvec_init": MD2 | {"loss.lambda_velocity": 0.1, "loss.velocity_target": "vector", "model.init_depth": 10.0},
    "md2_tvec_init_ts1": MD2 | {"loss.lambda_velocity": 0.1, "loss.velocity_target": "vector", "model.init_depth": 10.0, "model.pose_translation_scale": 1.0},
    "md2_vel_init_ts1": MD2 | {"loss.lambda_velocity": 0.1, "model.init_depth": 10.0, "model.pose_translation_scale": 1.0},
    "dasp_paper_vel": dasp_recipe(VEL),
    "dasp_md2_vel": dasp_recipe(MD2 | VEL),
    "md2_vel_best": MD2 | VEL,
    "dasp_md2_vel_advwarm": dasp_recipe(MD2 | VEL | {"loss.adversarial_warmup_steps": 100}),
    "dasp_paper_vel_advwarm": dasp_recipe(VEL | {"loss.adversarial_warmup_steps": 100}),
    "dasp_md2_vel_g01": dasp_recipe(MD2 | VEL | {"loss.weight_g": 0.1}),
    "dasp_md2_vel_far": dasp_recipe(MD2 | VEL | {"model.max_depth": 1000.0}),
    "dasp_paper_vel_g01": dasp_recipe(VEL | {"loss.weight_g": 0.1}),
    # The stable-game screen (issue: DASP's gain on every seed): one lever at a time on top of
    # dasp_md2_vel_g01, then the best ones combined.
    "g01_guard": G01 | {"game.guard_gap": 0.5, "game.guard_release": 0.2},
    "g01_guard025": G01 | {"game.guard_gap": 0.25, "game.guard_release": 0.1},
    "g01_r1": G01 | {"game.r1_gamma": 0.5},
    "g01_sn": G01 | {"discriminator.spectral_norm": True},
    "g01_beta05": G01 | {"optim.beta1_d": 0.5},
    "g01_pool": G01 | {"game.fake_pool_size": 50},
    "g001": G01 | {"loss.weight_g": 0.01},
    "t1": G01 | PROJ | {"discriminator.num_frames": 1},
    "t1_guard": G01 | PROJ | {"discriminator.num_frames": 1, "game.guard_gap": 0.5, "game.guard_release": 0.2},
    "p8": G01 | PROJ,
    "p8_guard": G01 | PROJ | {"game.guard_gap": 0.5, "game.guard_release": 0.2},
    "ctl_no_gan": G01 | {"loss.weight_g": 0.0},
    "ctl_baseline_all_frames": MD2 | VEL | {"model.depth_frames": "all"},
    "md2_tvec_init_far": MD2 | {"loss.lambda_velocity": 0.1, "loss.velocity_target": "vector",
                                "model.init_depth": 10.0, "model.min_depth": 0.5, "model.max_depth": 300.0},
}


def method_config(overrides: dict) -> MethodConfig:
    tree = MethodConfig().model_dump()
    for key, value in (BASE | overrides).items():
        node = tree
        *path, leaf = key.split(".")
        for p in path:
            node = node[p]
        node[leaf] = value
    tree["discriminator"]["enabled"] = overrides.get("discriminator.enabled", False)
    return MethodConfig.model_validate(tree)


def render(seed: int, split: str, domain: str, n_seq: int, frames: int, h: int, w: int, fps: float) -> dict:
    """Windows (frames, K, pose_gt, depth) of n_seq synthetic sequences, cached on disk."""
    from pipeline.sources.synthetic_config import SyntheticConfig
    from pipeline.sources.synthetic_render import render_sequence

    CACHE.mkdir(exist_ok=True)
    path = CACHE / f"{seed}_{split}_{domain}_{n_seq}x{frames}_{h}x{w}_{fps:g}fps.npz"
    if path.exists():
        return dict(np.load(path))
    cfg = SyntheticConfig(height=h, width=w, frames_per_sequence=frames, seed=seed, fps=fps)
    ids = [-1, 0, 1]
    out = {"frames": [], "K": [], "pose_gt": [], "depth": []}
    for s in range(n_seq):
        seq = render_sequence(cfg, s, domain, split=split)
        for i in range(1, frames - 1):
            out["frames"].append(seq.frames[i - 1 : i + 2])
            out["K"].append(seq.K.astype(np.float32))
            window = torch.from_numpy(seq.poses[[i + k for k in ids]])
            out["pose_gt"].append(relative_poses(window, ids.index(0)).float().numpy())
            out["depth"].append(seq.depths[i])
    arrays = {k: np.stack(v) for k, v in out.items()}
    np.savez(path, **arrays)
    return arrays


def batches(data: dict, batch_size: int, rng: np.random.Generator):
    n = len(data["frames"])
    while True:
        for idx in np.array_split(rng.permutation(n), n // batch_size):
            idx = idx[:batch_size]
            yield {
                "frames": torch.from_numpy(data["frames"][idx]).permute(0, 1, 4, 2, 3).float() / 255,
                "K": torch.from_numpy(data["K"][idx]),
                "pose_gt": torch.from_numpy(data["pose_gt"][idx]),
            }


@torch.no_grad()
def picture(depth_net, data: dict, cfg: MethodConfig, path: Path, rows: int = 4) -> None:
    """Held-out frames: image | prediction (median-scaled) | GT, as a PNG."""
    from pipeline.viz import colorize_depth, contact_sheet, save_png

    depth_net.eval()
    sheet = []
    for i in np.linspace(0, len(data["frames"]) - 1, rows).astype(int):
        img = torch.from_numpy(data["frames"][i, 1]).permute(2, 0, 1)[None].float() / 255
        pred = disp_to_depth(depth_net(img)[0], cfg.model.min_depth, cfg.model.max_depth)[1][0, 0].numpy()
        gt = data["depth"][i]
        valid = gt > 0
        pred = pred * np.median(gt[valid]) / np.median(pred[valid])
        sheet.append([data["frames"][i, 1], colorize_depth(np.clip(pred, 0, 60), max_depth=60),
                      colorize_depth(gt, max_depth=60)])
    depth_net.train()
    save_png(path, contact_sheet(sheet, labels=[["image", "prediction (median-scaled)", "ground truth"]]))


@torch.no_grad()
def evaluate(depth_net, data: dict, cfg: MethodConfig, every: int = 4) -> dict:
    """abs_rel@60 with and without median scaling, the constant's, and the health signals."""
    depth_net.eval()
    preds, gts, sat = [], [], []
    for i in range(0, len(data["frames"]), every):
        img = torch.from_numpy(data["frames"][i, 1]).permute(2, 0, 1)[None].float() / 255
        disp = depth_net(img)[0]
        sat.append(disp)
        preds.append(disp_to_depth(disp, cfg.model.min_depth, cfg.model.max_depth)[1][0, 0].numpy())
        gts.append(data["depth"][i])
    depth_net.train()
    out = {}
    for name, median in (("", True), ("metric_", False)):
        out[f"{name}abs_rel_60"] = float(np.mean(
            [compute_depth_metrics(g, p, 1e-3, 60.0, median_scaling=median)["abs_rel"] for g, p in zip(gts, preds, strict=True)]))
    out["const_abs_rel_60"] = float(np.mean(
        [compute_depth_metrics(g, np.ones_like(g), 1e-3, 60.0)["abs_rel"] for g in gts]))
    out["ratio"] = out["abs_rel_60"] / out["const_abs_rel_60"]
    out["metric_ratio"] = out["metric_abs_rel_60"] / out["const_abs_rel_60"]
    out |= health.depth_health(np.stack(preds), np.stack(gts), torch.cat(sat), cap=60.0)
    return out


@torch.no_grad()
def teacher_priors(depth_net, day: dict, cfg: MethodConfig) -> np.ndarray:
    """The teacher's depth for every frame of every day window: N x 3 x 1 x H x W (the priors)."""
    depth_net.eval()
    out = []
    for i in range(0, len(day["frames"]), 16):
        frames = torch.from_numpy(day["frames"][i : i + 16]).permute(0, 1, 4, 2, 3).float() / 255
        disp = depth_net(frames.flatten(0, 1))[0]
        depth = disp_to_depth(disp, cfg.model.min_depth, cfg.model.max_depth)[1]
        out.append(depth.unflatten(0, frames.shape[:2]).numpy())
    depth_net.train()
    return np.concatenate(out)


def run(recipe: str, seed: int, steps: int, eval_every: int, train: dict, val: dict, threads: int,
        picture_dir: Path | None = None, priors: np.ndarray | None = None, ema_decay: float | None = None) -> dict:
    torch.set_num_threads(threads)
    cfg = method_config(RECIPES[recipe])
    adversarial = cfg.discriminator.enabled
    if adversarial and priors is None:
        raise ValueError(f"recipe {recipe} is a DASP recipe: pass --teacher-recipe")
    torch.manual_seed(seed)
    depth_net, pose_net, disc = build_models(cfg)
    game = Game(cfg.game, torch.Generator().manual_seed(seed + 1)) if adversarial else None
    ema = build_ema(depth_net, cfg.model_copy(update={"optim": cfg.optim.model_copy(update={"ema_decay": ema_decay})}))
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    sched = make_scheduler(opt_g, 10**9, cfg.optim)
    sched_d = make_discriminator_scheduler(opt_d, 10**9, cfg.optim)
    rng = np.random.default_rng(seed)
    it = batches(train, cfg.optim.batch_size, rng)
    curve, t0 = [], time.perf_counter()
    gen = torch.Generator().manual_seed(seed)
    for step in range(steps):
        batch = augment_windows(next(it), cfg.augment, gen)
        prior = None
        if adversarial:
            frames = temporal_indices(cfg.model.frame_ids, cfg.discriminator.num_frames)  # D's T of the 3
            prior = torch.from_numpy(priors[rng.integers(0, len(priors), cfg.optim.batch_size)][:, frames])
        losses = training_step(depth_net, pose_net, disc, opt_g, opt_d, batch, prior, cfg, step=step, game=game)
        if game is not None and game.event:
            print(f"  {recipe} seed {seed} step {step + 1}: game guard {game.event} "
                  f"(mean gap {game.guard.mean_gap():.2f})", flush=True)
        if ema is not None:
            ema.update_parameters(depth_net)
        sched.step()
        if sched_d is not None:
            sched_d.step()
        if (step + 1) % eval_every == 0 or step + 1 == steps:
            ev = evaluate(depth_net, val["val"], cfg)
            ev["test"] = evaluate(depth_net, val["test"], cfg)
            if ema is not None:
                ev["ema"] = {"val": evaluate(ema.module, val["val"], cfg), "test": evaluate(ema.module, val["test"], cfg)}
            if game is not None:
                ev["d_steps_skipped"] = game.guard.skipped
            ev |= {"step": step + 1, "seconds": round(time.perf_counter() - t0, 1),
                   **{k: round(v, 5) for k, v in losses.items()}}
            curve.append(ev)
            print(f"  {recipe} seed {seed} step {step + 1}: ratio {ev['ratio']:.3f} (test {ev['test']['ratio']:.3f}) "
                  f"metric {ev['metric_ratio']:.3f} "
                  f"corr {ev['log_corr']:.2f} spread {ev['spread']:.3f} sat {ev['saturated']:.2f} "
                  f"photo {losses['loss_photo']:.4f}"
                  + (f" | ema {ev['ema']['val']['ratio']:.3f} (test {ev['ema']['test']['ratio']:.3f})" if ema else "")
                  + (f" | d {losses['d_real']:.2f}/{losses['d_fake']:.2f} skipped {game.guard.skipped}" if game else "")
                  + f" ({ev['seconds']:.0f}s)", flush=True)
    if picture_dir is not None:
        picture_dir.mkdir(parents=True, exist_ok=True)
        picture(depth_net, val["test"], cfg, picture_dir / f"{recipe}_seed{seed}.png")
    return {"recipe": recipe, "overrides": RECIPES[recipe], "seed": seed, "curve": curve, "final": curve[-1],
            "depth_net": depth_net}


def reported(row: dict, rule: str) -> dict:
    """The evaluation a rule reports: ``final`` (the last step's weights), ``best`` (the step with
    the best validation ratio), ``ema`` (the EMA's last step) or ``ema_best``."""
    curve = row["curve"]
    if rule.startswith("ema"):
        evals = [{"step": e["step"], **e["ema"]["val"], "test": e["ema"]["test"]} for e in curve if "ema" in e]
        if not evals:
            return {}
    else:
        evals = [{"step": e["step"], "ratio": e["ratio"], "test": e["test"]} for e in curve]
    return min(evals, key=lambda e: e["ratio"]) if rule.endswith("best") else evals[-1]


RULES = ("final", "best", "ema", "ema_best")


def table(paths: list[Path]) -> str:
    """Markdown: test ratio per recipe and seed under every reporting rule (validation in brackets)."""
    rows, seen = [], set()
    for path in paths:
        for row in json.loads(Path(path).read_text())["rows"]:
            key = (row["recipe"], row["seed"], row.get("role"))
            if row.get("role") != "teacher" and key not in seen:
                seen.add(key)
                rows.append(row)
    lines = ["| recipe | seed | " + " | ".join(f"{r}: test (val)" for r in RULES) + " | val curve |",
             "|---|---|" + "---|" * (len(RULES) + 1)]
    for row in sorted(rows, key=lambda r: (r["recipe"], r["seed"])):
        cells = []
        for rule in RULES:
            e = reported(row, rule)
            cells.append(f"{e['test']['ratio']:.3f} ({e['ratio']:.3f})" + (f" @{e['step']}" if rule.endswith("best") else "")
                         if e else "")
        curve = " ".join(f"{e['ratio']:.2f}" for e in row["curve"])
        lines.append(f"| {row['recipe']} | {row['seed']} | " + " | ".join(cells) + f" | {curve} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recipes", nargs="+", default=["md2_vel_init"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--eval-every", type=int, default=100)
    ap.add_argument("--domain", choices=["day", "night"], default="day")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--fps", type=float, default=16.0, help="synthetic frame rate: ego-motion per frame = speed / fps")
    ap.add_argument("--tag", default="")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--table", nargs="+", type=Path, default=None,
                    help="print the per-seed table of these result JSONs under every reporting rule, and stop")
    ap.add_argument("--teacher-recipe", default=None, help="train this recipe on day first; its priors feed DASP recipes")
    ap.add_argument("--teacher-steps", type=int, default=300)
    ap.add_argument("--pictures", type=Path, default=None, help="folder for a held-out picture per run")
    ap.add_argument("--ema", type=float, default=None, help="also score an EMA of the depth net's weights (decay)")
    args = ap.parse_args(argv)
    if args.list:
        print(json.dumps(RECIPES, indent=1))
        return
    if args.table:
        print(table(args.table))
        return
    h, w = BASE["model.height"], BASE["model.width"]
    train = render(TRAIN_SEED, "train", args.domain, 4, 60, h, w, args.fps)
    held = {"val": render(VAL_SEED, "val", args.domain, 2, 40, h, w, args.fps),
            "test": render(TEST_SEED, "val", args.domain, 2, 40, h, w, args.fps)}
    rows, teachers = [], {}
    for seed in args.seeds if args.teacher_recipe else []:
        day = render(TRAIN_SEED, "train", "day", 4, 60, h, w, args.fps)
        day_held = {"val": render(VAL_SEED, "val", "day", 2, 40, h, w, args.fps),
                    "test": render(TEST_SEED, "val", "day", 2, 40, h, w, args.fps)}
        cached = CACHE / f"teacher_{args.teacher_recipe}_{seed}_{args.teacher_steps}_{args.fps:g}fps.npz"
        print(f"teacher {args.teacher_recipe} seed {seed} on day", flush=True)
        if cached.exists():
            teachers[seed] = np.load(cached)["priors"]
            print(f"  priors reused from {cached}", flush=True)
            continue
        tcfg = method_config(RECIPES[args.teacher_recipe])
        row = run(args.teacher_recipe, seed, args.teacher_steps, args.eval_every, day, day_held, args.threads)
        row["role"] = "teacher"
        row["on_night"] = {name: evaluate(row["depth_net"], data, tcfg) for name, data in held.items()}
        rows.append(row)
        teachers[seed] = teacher_priors(row["depth_net"], day, tcfg)
        np.savez(cached, priors=teachers[seed])
        print(f"  teacher on held-out night: val {row['on_night']['val']['ratio']:.3f} "
              f"test {row['on_night']['test']['ratio']:.3f}", flush=True)
    name = "bench_learning" + (f"_{args.tag}" if args.tag else "")
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / f"{name}.json"

    def write() -> None:  # after every row, so that a stopped run keeps what it finished
        for row in rows:
            row.pop("depth_net", None)
        tmp = out.with_suffix(".partial")
        tmp.write_text(json.dumps({"machine": machine(), "domain": args.domain, "fps": args.fps,
                                   "seeds": {"train": TRAIN_SEED, "val": VAL_SEED, "test": TEST_SEED},
                                   "steps": args.steps, "ema_decay": args.ema, "rows": rows}, indent=1))
        tmp.replace(out)

    for recipe in args.recipes:
        for seed in args.seeds:
            rows.append(run(recipe, seed, args.steps, args.eval_every, train, held, args.threads, args.pictures,
                            priors=teachers.get(seed), ema_decay=args.ema))
            write()
    write()
    print("\n| recipe | seed | val ratio | test ratio | test metric ratio | test log corr |\n|---|---|---|---|---|---|")
    for r in rows:
        f = r["final"]
        t = f["test"]
        print(f"| {r['recipe']} | {r['seed']} | {f['ratio']:.3f} | {t['ratio']:.3f} | {t['metric_ratio']:.3f} | {t['log_corr']:.2f} |")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

"""One DASP training iteration: the G step, then the D step (Sec. III-C, Eqs. 8, 22-24).

The generator is the depth net plus the pose net. Depth is predicted for every frame of the
window in one batched forward pass, and pose for every source in one batched pass, so that a
DDP-wrapped net runs exactly one forward per step.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from dasp import geometry
from dasp.config import MethodConfig
from dasp.game import Game, r1_penalty
from dasp.losses import SelfSupervisedLoss, VelocityLoss, ViewInputs, lsgan_d_loss, lsgan_g_loss
from dasp.nets.depth_net import DepthNet, PoseNet
from dasp.nets.discriminator import build_discriminator, normalize_depth_sequence
from dasp.schedule import linear_ramp


def unwrap(module: nn.Module | None) -> nn.Module | None:
    """The module inside a DDP (or similar) wrapper."""
    return getattr(module, "module", module)


def temporal_indices(frame_ids: list[int], num_frames: int) -> list[int]:
    """Indices into ``frame_ids`` of the ``num_frames`` frames nearest the target, in time order.

    Ties prefer the past, so T=2 on [-1, 0, 1] takes [-1, 0]. The prior reader uses the same rule.
    """
    if num_frames > len(frame_ids):
        raise ValueError(
            f"discriminator.num_frames={num_frames} needs at least that many frame_ids, got {frame_ids}"
        )
    order = sorted(range(len(frame_ids)), key=lambda i: (abs(frame_ids[i]), frame_ids[i]))
    return sorted(order[:num_frames])


def build_models(cfg: MethodConfig, with_discriminator: bool | None = None):
    """(depth_net, pose_net, discriminator or None) for the method config."""
    depth_net = DepthNet.create(cfg.model.num_layers, weights_path=cfg.model.imagenet_weights)
    if cfg.model.init_depth is not None:
        depth_net.decoder.init_depth(cfg.model.init_depth, cfg.model.min_depth, cfg.model.max_depth)
    pose_net = PoseNet.from_config(cfg.model)
    use_d = cfg.discriminator.enabled if with_discriminator is None else with_discriminator
    discriminator = build_discriminator(cfg.discriminator) if use_d else None
    return depth_net, pose_net, discriminator


def set_memory_format(nets, name: str) -> None:
    """The nets' weights in ``train.memory_format``, in place (before their optimisers exist):
    the trainer's ``train.memory_format`` and bench_step's lever."""
    layout = {"contiguous": torch.contiguous_format, "channels_last": torch.channels_last}[name]
    for net in nets:
        if net is not None:
            net.to(memory_format=layout)


def _betas_d(cfg: MethodConfig) -> tuple[float, float]:
    return (cfg.optim.beta1 if cfg.optim.beta1_d is None else cfg.optim.beta1_d, cfg.optim.beta2)


def build_optimizers(depth_net, pose_net, discriminator, cfg: MethodConfig):
    """Two Adam optimisers, G (depth + pose) and D, as docs/DESIGN.md describes."""
    betas = (cfg.optim.beta1, cfg.optim.beta2)
    params_g = [p for p in list(depth_net.parameters()) + list(pose_net.parameters()) if p.requires_grad]
    opt_g = torch.optim.Adam(params_g, lr=cfg.optim.lr_peak, betas=betas)
    opt_d = None
    if discriminator is not None:
        opt_d = torch.optim.Adam(discriminator.parameters(), lr=cfg.optim.lr_d, betas=_betas_d(cfg))
    return opt_g, opt_d


def apply_optimizer_settings(opt_g, opt_d, scheduler, scheduler_d, cfg: MethodConfig) -> None:
    """Give restored optimisers and schedules the config's peak rates and betas.

    A loaded Adam ``state_dict`` brings back the rates and betas it was saved with, and a
    LambdaLR its ``base_lrs``; after a PBT exploit the config holds new ones (Ray's own DCGAN
    PBT example re-applies them the same way). With the saved values this changes nothing:
    the rate is recomputed as LambdaLR computes it, ``base_lr * lambda(last_epoch)``."""
    for opt, sched, peak, betas in ((opt_g, scheduler, cfg.optim.lr_peak, (cfg.optim.beta1, cfg.optim.beta2)),
                                    (opt_d, scheduler_d, cfg.optim.lr_d, _betas_d(cfg))):
        if opt is None:
            continue
        if sched is not None:
            sched.base_lrs = [peak] * len(opt.param_groups)
        for i, group in enumerate(opt.param_groups):
            group["betas"] = betas
            group["initial_lr"] = peak
            group["lr"] = peak * sched.lr_lambdas[i](sched.last_epoch) if sched is not None else peak


def build_ema(depth_net: nn.Module, cfg: MethodConfig) -> AveragedModel | None:
    """An EMA of the (unwrapped) depth net's weights and buffers with ``optim.ema_decay``, on
    the net's device; ``ema.update_parameters(net)`` after each step, ``ema.module`` to predict."""
    decay = cfg.optim.ema_decay
    if decay is None:
        return None
    if not cfg.optim.ema_warmup:
        return AveragedModel(unwrap(depth_net), multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)

    def warmed_up_ema(ema_params, model_params, num_averaged):
        # TensorFlow's ExponentialMovingAverage(num_updates) rule: the horizon grows with the
        # steps averaged, so early weights (a random net) leave the average within tens of steps.
        n = float(num_averaged)
        get_ema_multi_avg_fn(min(decay, (1 + n) / (10 + n)))(ema_params, model_params, num_averaged)

    return AveragedModel(unwrap(depth_net), multi_avg_fn=warmed_up_ema, use_buffers=True)


def source_indices(cfg: MethodConfig) -> list[int]:
    """Indices into ``frame_ids`` of the frames L_self warps from (``loss.source_frame_ids``)."""
    return [cfg.model.frame_ids.index(i) for i in cfg.source_frame_ids()]


def depth_frame_indices(cfg: MethodConfig, adversarial: bool) -> list[int]:
    """Indices into ``frame_ids`` whose depth some loss needs: the target always; L_self's
    sources for L_geom / L_proj; the discriminator's T frames for L_G. Monodepth2's loss needs
    only the target's, which makes its step about 1.5x faster on a 3-frame window. With
    ``model.depth_frames: all``, every frame."""
    frame_ids = cfg.model.frame_ids
    if cfg.model.depth_frames == "all":
        return list(range(len(frame_ids)))
    needed = {frame_ids.index(0)}
    if cfg.loss.use_geom or cfg.loss.use_proj:
        needed.update(source_indices(cfg))
    if adversarial:
        needed.update(temporal_indices(frame_ids, cfg.discriminator.num_frames))
    return sorted(needed)


def predict_window(depth_net, pose_net, frames: torch.Tensor, K3: torch.Tensor, frame_ids: list[int],
                   depth_frames: list[int] | None = None, sources: list[int] | None = None):
    """Disparities for the ``depth_frames`` (default: all) and T_t->s for the ``sources``
    (indices into ``frame_ids``; default: every frame but the target), batched.

    frames: B x F x 3 x H x W. Returns (disps[frame][scale], poses[source], sources);
    ``disps[i]`` is None for a frame outside ``depth_frames``.
    """
    b, f = frames.shape[:2]
    target = frame_ids.index(0)
    chosen = list(range(f)) if depth_frames is None else list(depth_frames)
    flat = frames[:, chosen].flatten(0, 1)
    disps_flat = depth_net(flat)
    disps: list = [None] * f
    for j, i in enumerate(chosen):
        disps[i] = [d.unflatten(0, (b, len(chosen)))[:, j] for d in disps_flat]
    if sources is None:
        sources = [i for i in range(f) if i != target]
    # Monodepth2 order: the pose net always sees the temporally earlier frame first.
    first = torch.cat([frames[:, min(i, target)] for i in sources])
    second = torch.cat([frames[:, max(i, target)] for i in sources])
    axisangle, translation = pose_net(first, second)
    poses = []
    for k, i in enumerate(sources):
        sl = slice(k * b, (k + 1) * b)
        poses.append(
            geometry.pose_vec_to_mat(axisangle[sl], translation[sl], invert=frame_ids[i] < 0)
        )
    return disps, poses, sources


def self_supervised_losses(disps, poses, sources, frames, K3, frame_ids, loss_fn, step=None):
    target = frame_ids.index(0)
    K = geometry.K_to_4x4(K3)
    views = ViewInputs(
        target=frames[:, target],
        sources=[frames[:, i] for i in sources],
        target_disps=disps[target],
        source_disps=[disps[i] for i in sources] if all(disps[i] is not None for i in sources) else None,
        poses=poses,
        K=K,
        inv_K=torch.linalg.inv(K),
    )
    return loss_fn(views, step=step)


def adversarial_weight(cfg: MethodConfig, step: int | None) -> float:
    """weight_g at ``step``, ramped linearly over ``loss.adversarial_warmup_steps``."""
    return cfg.loss.weight_g * linear_ramp(step, cfg.loss.adversarial_warmup_steps)


def depth_sequence(disps, indices, cfg: MethodConfig) -> torch.Tensor:
    """B x T x 1 x H x W full-resolution depth for the discriminator's frames."""
    seq = [
        geometry.disp_to_depth(disps[i][0], cfg.model.min_depth, cfg.model.max_depth)[1]
        for i in indices
    ]
    return torch.stack(seq, 1)


def gradient_sizes(loss_self: torch.Tensor, loss_g: torch.Tensor, output: torch.Tensor) -> dict:
    """||dL_self/d output||, ||dL_G/d output|| and their ratio g/self, keeping the graph."""
    sizes = {}
    for name, loss in (("grad_self", loss_self), ("grad_g", loss_g)):
        (grad,) = torch.autograd.grad(loss, output, retain_graph=True, allow_unused=True)
        sizes[name] = torch.zeros(()) if grad is None else grad.detach().norm()
    sizes["grad_ratio"] = sizes["grad_g"] / sizes["grad_self"].clamp_min(1e-12)
    return sizes


def mean_over_ranks(*values: torch.Tensor) -> list[float]:
    """The scalars' means over the DDP ranks (as they are without torch.distributed), so that
    every rank takes the same game-guard decision and the collectives stay in step."""
    stacked = torch.stack([v.detach().float() for v in values])
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.all_reduce(stacked)
        stacked /= torch.distributed.get_world_size()
    return stacked.tolist()


def _optimise(loss: torch.Tensor, optimizer, max_norm: float | None, scaler=None) -> None:
    """Backward, optional gradient clipping (on unscaled gradients under fp16), step."""
    optimizer.zero_grad(set_to_none=True)
    params = [p for group in optimizer.param_groups for p in group["params"]]
    if scaler is not None:
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
    else:
        loss.backward()
    if max_norm is not None:
        torch.nn.utils.clip_grad_norm_(params, max_norm)
    if scaler is not None:
        scaler.step(optimizer)
    else:
        optimizer.step()


def training_step(
    depth_net: nn.Module,
    pose_net: nn.Module,
    discriminator: nn.Module | None,
    opt_g: torch.optim.Optimizer,
    opt_d: torch.optim.Optimizer | None,
    batch: dict,
    prior: torch.Tensor | None,
    cfg: MethodConfig,
    loss_fn: SelfSupervisedLoss | None = None,
    autocast: contextlib.AbstractContextManager | None = None,
    scaler: torch.amp.GradScaler | None = None,
    step: int | None = None,
    measure_gradients: bool = False,
    game: Game | None = None,
) -> dict[str, float]:
    """G step (L_self + weight_g * L_G), then D step (weight_d * L_D) on detached fakes.

    batch: {"frames": B x F x 3 x H x W in [0, 1], "K": B x 3 x 3, optional "frames_aug" (the
    jittered net input of dasp.augment), and with
    loss.lambda_velocity "pose_gt": B x F x 4 x 4 GT T_t->s per frame}; prior: B x T x 1 x H x W
    teacher depth, or None when there is no adversarial branch (stages day, night_baseline).
    ``measure_gradients`` adds ``grad_self``, ``grad_g`` and ``grad_ratio``: the norms of
    L_self's and weight_g x L_G's gradients at the target's full-resolution disparity (the
    depth net's output), and their ratio (two extra backward passes through the losses only).
    ``game`` (:class:`dasp.game.Game`, kept by the caller across steps) adds the stabilisers of
    ``cfg.game``: instance noise on what D sees, the fake pool, lazy R1, and the guard, which
    skips D's step (D then runs without gradients, to keep watching the gap) while D wins.
    """
    loss_fn = loss_fn or SelfSupervisedLoss(cfg.loss, cfg.model.min_depth, cfg.model.max_depth)
    autocast = autocast or contextlib.nullcontext()
    adversarial = discriminator is not None and prior is not None
    losses, fake = generator_losses(depth_net, pose_net, unwrap(discriminator) if adversarial else None,
                                    batch, cfg, loss_fn, autocast, step, measure_gradients, game)
    _optimise(losses["loss_total_g"], opt_g, cfg.optim.grad_clip, scaler)
    if adversarial and opt_d is not None:
        losses.update(discriminator_step(discriminator, opt_d, fake, prior, cfg, autocast, scaler, game))
    if scaler is not None:
        scaler.update()
    return {k: float(v.detach()) for k, v in losses.items()}


def generator_losses(depth_net, pose_net, d_inner, batch: dict, cfg: MethodConfig, loss_fn, autocast,
                     step: int | None, measure_gradients: bool, game: Game | None):
    """(losses with ``loss_total_g``, the fake depth sequence D judges or None): L_self, the
    velocity term and, with ``d_inner`` (D unwrapped), weight_g x L_G (Eqs. 8, 23).

    D's parameters do not require grad here and D is called unwrapped, so D receives no
    gradient and DDP sees no D forward without a backward."""
    frames, K3 = batch["frames"], batch["K"]
    frame_ids = cfg.model.frame_ids
    adversarial = d_inner is not None
    with autocast:
        # The nets see the colour-jittered frames where there are some; the losses the plain ones.
        disps, poses, sources = predict_window(
            depth_net, pose_net, batch.get("frames_aug", frames), K3, frame_ids,
            depth_frame_indices(cfg, adversarial), source_indices(cfg),
        )
    # Geometry (matrix inverse, warping) in float32 regardless of AMP.
    disps32 = [None if per_frame is None else [d.float() for d in per_frame] for per_frame in disps]
    poses32 = [p.float() for p in poses]
    losses = self_supervised_losses(disps32, poses32, sources, frames, K3, frame_ids, loss_fn, step)
    total_g = losses["loss_self"]
    if cfg.loss.lambda_velocity > 0:
        if "pose_gt" not in batch:
            raise ValueError(
                "loss.lambda_velocity > 0 needs GT ego-motion: windows whose json carries 'poses' "
                "(batch key 'pose_gt'); set loss.lambda_velocity: 0 for data without it"
            )
        gt = batch["pose_gt"].float()
        losses["loss_velocity"] = VelocityLoss(cfg.loss.velocity_target)(poses32, [gt[:, i] for i in sources])
        total_g = total_g + cfg.loss.lambda_velocity * losses["loss_velocity"]
    fake = None
    if adversarial:
        indices = temporal_indices(frame_ids, cfg.discriminator.num_frames)
        fake = normalize_depth_sequence(depth_sequence(disps32, indices, cfg))
        d_inner.requires_grad_(False)
        with autocast:
            loss_g = lsgan_g_loss(d_inner(game.noise(fake) if game else fake).float())
        d_inner.requires_grad_(True)
        losses["loss_g"] = loss_g
        weighted_g = adversarial_weight(cfg, step) * loss_g
        total_g = total_g + weighted_g
        if measure_gradients:
            losses.update(gradient_sizes(losses["loss_self"], weighted_g, disps32[frame_ids.index(0)][0]))
    losses["loss_total_g"] = total_g
    return losses, fake


def discriminator_step(discriminator, opt_d, fake: torch.Tensor, prior: torch.Tensor, cfg: MethodConfig,
                       autocast, scaler, game: Game | None) -> dict:
    """D's step on the priors (real) and the detached fakes: weight_d x L_D (Eq. 24), with the
    stabilisers of ``game``. Returns loss_d, d_real, d_fake (and loss_r1, d_gap, d_skipped)."""
    d_inner = unwrap(discriminator)
    losses = {}
    real = normalize_depth_sequence(prior.float())
    fake_d = game.pool.query(fake.detach()) if game else fake.detach()
    skip = game is not None and game.guard.engaged
    with_r1 = game is not None and not skip and game.r1_due()
    if game:
        real, fake_d = game.noise(real), game.noise(fake_d)
    if with_r1:
        real = real.detach().requires_grad_(True)
    # One forward over real and fake together: one DDP forward per backward. R1's double
    # backward needs attention's math kernel (the fused ones have no second derivative).
    kernels = sdpa_kernel(SDPBackend.MATH) if with_r1 else contextlib.nullcontext()
    with autocast, torch.set_grad_enabled(not skip), kernels:
        logits = (d_inner if skip else discriminator)(torch.cat([real, fake_d])).float()
    real_logits, fake_logits = logits.split([real.shape[0], fake_d.shape[0]])
    loss_d = cfg.loss.weight_d * lsgan_d_loss(real_logits, fake_logits)
    if with_r1:
        losses["loss_r1"] = r1_penalty(real_logits, real)
        # Lazy regularisation: every r1_every-th step, scaled by r1_every (StyleGAN2).
        loss_d = loss_d + 0.5 * game.cfg.r1_gamma * game.cfg.r1_every * losses["loss_r1"]
    if not skip:
        _optimise(loss_d, opt_d, cfg.optim.grad_clip, scaler)
    losses["loss_d"] = loss_d
    losses["d_real"] = real_logits.mean()
    losses["d_fake"] = fake_logits.mean()
    if game is not None:
        game.d_steps += 0 if skip else 1
        game.guard.skipped += int(skip)
        # The all-reduce only where a decision hangs on it: the guard on.
        observed = (losses["d_real"], losses["d_fake"])
        gaps = mean_over_ranks(*observed) if game.guard.gap is not None else [float(v.detach()) for v in observed]
        game.event = game.guard.observe(*gaps)
        losses["d_gap"] = torch.tensor(game.guard.mean_gap())
        losses["d_skipped"] = torch.tensor(float(skip))
    return losses

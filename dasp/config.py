"""The method's own configuration: one pydantic tree, every field with the paper's default.

A wrong key or value fails at once (``extra="forbid"``), and pydantic's error names the
field's path. The pipeline's job config (``pipeline/config.py``) nests this tree under ``method``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class StrictModel(BaseModel):
    """Base for every config model: unknown keys are errors, and values are re-validated on set."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def multiple_of_32(size: int) -> int:
    """A training image side: the encoder halves it 5 times (ResNet), so it must divide by 32."""
    if size <= 0 or size % 32:
        raise ValueError(f"must be a positive multiple of 32 (training halves it 5 times), got {size}; "
                         f"try {max(32, round(size / 32) * 32)}")
    return size


class ModelConfig(StrictModel):
    """Depth net and pose net (Monodepth2 shape, Sec. III-A)."""

    num_layers: Literal[18, 50] = Field(18, description="ResNet depth of both encoders.")
    imagenet_weights: str | None = Field(
        None,
        description="ImageNet weights for both encoders: a torchvision weight name (IMAGENET1K_V1, "
        "downloaded once into torch.hub's cache), a local .pth file, or an s3:// URL (fetched by the "
        "pipeline); None starts from random weights.",
    )
    init_from: str | None = Field(
        None,
        description="Start the depth and pose nets (whole: encoders and decoders) from this dasp "
        "checkpoint's trained weights, e.g. the day teacher's (local, s3:// or models:/): the study's "
        "stand-in for the paper's ImageNet start, which cannot be downloaded here. Loaded after "
        "imagenet_weights; None: no such start.",
    )
    height: int = Field(192, description="Training image height (pixels); divisible by 32.")
    width: int = Field(640, description="Training image width (pixels); divisible by 32.")
    min_depth: float = Field(0.1, description="Depth of disparity 1 (metres, Monodepth2).")
    max_depth: float = Field(100.0, description="Depth of disparity 0 (metres, Monodepth2).")
    frame_ids: list[int] = Field(
        [-1, 0, 1], description="Frames of a training window relative to the target 0."
    )
    num_scales: int = Field(4, description="Decoder output scales used by the losses.")
    depth_frames: Literal["needed", "all"] = Field(
        "needed",
        description="Frames of a window the depth net runs on: needed = only those some loss reads "
        "(the target alone for Monodepth2's loss); all = every frame, as DASP's step does, so that "
        "BatchNorm sees the same batch (the study's control row ctl_baseline_all_frames).",
    )
    pose_translation_scale: float = Field(
        0.01, gt=0,
        description="Factor on the pose decoder's translation output (Monodepth2: 0.01, as for "
        "rotation). With loss.lambda_velocity the translation is metric (0.5 m a frame on the "
        "synthetic world), which Adam reaches ~100x sooner from a factor of 1 (docs/learning.md).",
    )
    init_depth: float | None = Field(
        None, gt=0,
        description="Initialise the disparity convs' bias so that a fresh net predicts about this "
        "depth (metres); None keeps PyTorch's init (sigmoid 0.5, ~2 x min_depth). Useful with "
        "loss.lambda_velocity, whose metric scale needs depths of metres from step 0.",
    )

    @field_validator("height", "width")
    @classmethod
    def _divisible_by_32(cls, v: int) -> int:
        return multiple_of_32(v)

    @field_validator("frame_ids")
    @classmethod
    def _has_target(cls, v: list[int]) -> list[int]:
        if 0 not in v or len(v) < 2 or sorted(v) != v or len(set(v)) != len(v):
            raise ValueError(f"must be sorted, unique, contain 0 and a source frame, got {v}")
        return v


class LossConfig(StrictModel):
    """L_self (Eq. 8) and the adversarial terms (Eqs. 22-24)."""

    lambda_photo: float = Field(0.7, ge=0, description="lambda_1: photometric loss x M_s.")
    lambda_smooth: float = Field(0.1, ge=0, description="lambda_2: edge-aware smoothness.")
    lambda_geom: float = Field(0.5, ge=0, description="lambda_3: geometric consistency.")
    lambda_proj: float = Field(0.5, ge=0, description="lambda_4: 3D projection consistency.")
    use_proj: bool = Field(True, description="Switch of the 3D projection loss (Table III 'Proj').")
    use_geom: bool = Field(True, description="Geometric consistency loss and its mask M_s.")
    use_automask: bool = Field(True, description="Monodepth2 auto-mask of static pixels.")
    proj_normalize: bool = Field(
        True, description="Divide L_proj by the mean target depth (see ProjectionConsistencyLoss)."
    )
    proj_trains_pose: bool = Field(
        True,
        description="L_proj's gradient reaches the pose net (the paper: Eq. 7 of depth and pose); false "
        "stops it at the pose, so L_proj trains depth only. With loss.lambda_velocity the pose is "
        "supervised, and through the pose L_proj's cheapest way down is t -> 0 with depth -> 0 "
        "(docs/study/results.md).",
    )
    ssim_alpha: float = Field(0.85, ge=0, le=1, description="alpha of the photometric loss.")
    consistency_warmup_steps: int = Field(
        0, ge=0, description="Ramp lambda_3 and lambda_4 linearly from 0 over these steps (0: off). "
        "From random weights the consistency terms alone pull depth flat (see SelfSupervisedLoss)."
    )
    lambda_velocity: float = Field(
        0.0, ge=0,
        description="Weak scale supervision from known ego-motion (packnet-sfm's velocity loss, "
        "weight 0.1 there): | ||t_pred|| - ||t_gt|| | per source frame. Not in the paper; 0 is off. "
        "Needs windows that carry GT poses; gives metric-scale depth.",
    )
    velocity_target: Literal["norm", "vector"] = Field(
        "norm",
        description="What lambda_velocity ties to the GT ego-motion: the translation's length "
        "(packnet-sfm) or the whole translation vector (its direction too).",
    )
    baseline_loss: Literal["monodepth2", "dasp"] = Field(
        "monodepth2",
        description="L_self of the stages without a discriminator (the day teacher and the night "
        "baseline): Monodepth2's own (MONODEPTH2_LOSS), as the paper's teacher and 'Monodepth2' row, "
        "or DASP's full L_self with the weights above.",
    )
    weight_g: float = Field(1.0, ge=0, description="Weight of L_G (Eq. 23) in the G step.")
    adversarial_warmup_steps: int = Field(
        0, ge=0,
        description="Ramp weight_g linearly from 0 over these steps (0: off; not in the paper). "
        "Measured on the small protocol: a 100-step ramp did not stop the flat collapse that "
        "weight_g 1 gave from random weights; weight_g 0.1 did (docs/learning.md).",
    )
    weight_d: float = Field(1.0, ge=0, description="Weight of L_D (Eq. 22) in the D step.")
    source_frame_ids: list[int] | None = Field(
        None,
        description="The source frames L_self warps from (a subset of model.frame_ids without 0); None: "
        "every frame but the target. Table II holds them at [-1, 1] while T reaches 5 on 5-frame windows.",
    )


MONODEPTH2_LOSS = {"lambda_photo": 1.0, "lambda_smooth": 1e-3, "use_geom": False, "use_proj": False}
"""Monodepth2's own L_self (photometric + 1e-3 x smoothness, auto-mask, min reprojection):
the loss of the paper's day teacher ("another Monodepth2") and of its "Monodepth2" row."""


def monodepth2_loss(loss: LossConfig) -> LossConfig:
    """``loss`` with Monodepth2's terms and weights (:data:`MONODEPTH2_LOSS`); other knobs kept."""
    return loss.model_copy(update=MONODEPTH2_LOSS)


class DiscriminatorConfig(StrictModel):
    """The SPLB discriminator (Sec. III-B) and its ablation switches (Tables II and III)."""

    enabled: bool = Field(True, description="Adversarial branch on (stage dasp) or off.")
    kind: Literal["splb", "patch"] = Field(
        "splb",
        description="splb: the paper's SPLB discriminator; patch: a plain PatchGAN on the T stacked "
        "maps (RNW's kind), Table III's 'SPLB x' rows #1-#2 (use_stlm / use_aslm are then unused).",
    )
    stlm_temporal: Literal["difference", "axial"] = Field(
        "difference",
        description="How STLM's Eq. 10 reads the layout H x C/2r x W x T: difference = a 3x3 conv on each "
        "frame's H x W plane, then x_{t+1} - x_t; axial = the conv runs on the (W, T) and (H, T) planes, "
        "so it also mixes neighbouring frames (docs/study/results.md compares both).",
    )
    use_stlm: bool = Field(True, description="Temporal branch STLM (Eqs. 9-14).")
    use_aslm: bool = Field(True, description="Spatial branch ASLM (Eqs. 15-19).")
    num_frames: Literal[1, 2, 3, 5] = Field(3, description="T: depth maps per sequence (Table II).")
    base_channels: int = Field(32, ge=4, description="Channels after the stem.")
    num_blocks: int = Field(4, ge=1, description="SPLB blocks (the paper stacks 4).")
    reduction: int = Field(2, ge=1, description="r: STLM channel compression.")
    num_heads: int = Field(4, ge=1, description="Heads of every axial attention.")
    spectral_norm: bool = Field(
        False, description="Spectral normalisation of every conv and linear layer of D (Miyato et al. "
        "2018; not in the paper): a 1-Lipschitz bound per layer.")

    @model_validator(mode="after")
    def _one_branch(self) -> "DiscriminatorConfig":
        if self.enabled and not (self.use_stlm or self.use_aslm):
            raise ValueError("an enabled discriminator needs use_stlm or use_aslm")
        return self


class GameConfig(StrictModel):
    """Stabilisers of the adversarial game (dasp.game; none is in the paper). Every default is
    off, as the paper trains; what validation picked for the small protocol is set in
    jobs/configs/demo.yaml (docs/learning.md, "The stable game")."""

    fake_pool_size: int = Field(
        0, ge=0, description="History of past fakes D also judges (pix2pix's ImagePool; RNW: 50); 0: off.")
    r1_gamma: float = Field(
        0.0, ge=0, description="R1 penalty gamma/2 E||grad D(real)||^2 on the priors (GAN_stability: 10); 0: off.")
    r1_every: int = Field(
        4, ge=1, description="Lazy R1: the penalty every this many D steps, scaled by it (StyleGAN2).")
    instance_noise: float = Field(
        0.0, ge=0, description="Std of Gaussian noise added to every mean-normalised map D sees; 0: off.")
    guard_gap: float | None = Field(
        None, gt=0, le=1,
        description="Game-health guard: skip D's step while the mean of d_real - d_fake over "
        "guard_window steps exceeds this (D winning outright; LSGAN's equilibrium is near 0); None: off.")
    guard_release: float = Field(
        0.3, ge=0, le=1, description="The guard lets D step again once the window's mean gap is below this.")
    guard_window: int = Field(20, ge=1, description="Steps in the guard's moving window of the gap.")

    @model_validator(mode="after")
    def _release_below_gap(self) -> "GameConfig":
        if self.guard_gap is not None and self.guard_release >= self.guard_gap:
            raise ValueError(f"guard_release ({self.guard_release}) must be below guard_gap ({self.guard_gap})")
        return self


class OptimConfig(StrictModel):
    """Adam with the paper's schedule: warm-up 3e-5 -> 1e-4 over 500 iterations, halved at epoch 15."""

    batch_size: int = Field(
        8, ge=1, description="Global batch: windows per step over all workers (the paper's 8); "
        "each of train.num_workers workers takes batch_size / num_workers."
    )
    epochs: int = Field(50, ge=1, description="Training epochs.")
    lr_start: float = Field(3e-5, gt=0, description="Learning rate at step 0.")
    lr_peak: float = Field(1e-4, gt=0, description="Learning rate after warm-up.")
    warmup_steps: int = Field(500, ge=0, description="Linear warm-up length (iterations).")
    decay_epochs: list[int] = Field([15], description="Epochs at which the lr is multiplied by decay_factor.")
    decay_factor: float = Field(0.5, gt=0, le=1, description="Step-decay factor.")
    lr_d: float = Field(1e-4, gt=0, description="Discriminator Adam learning rate at the schedule's peak.")
    lr_d_schedule: Literal["generator", "constant"] = Field(
        "generator",
        description="generator: D follows G's warm-up and decay (lr_d x lr(step) / lr_peak), the paper's "
        "one schedule for 'the network'; constant: lr_d throughout.",
    )
    beta1: float = Field(0.9, ge=0, lt=1, description="Adam beta1 (G and D).")
    beta2: float = Field(0.999, ge=0, lt=1, description="Adam beta2 (G and D).")
    beta1_d: float | None = Field(
        None, ge=0, lt=1, description="D's own Adam beta1 (CycleGAN: 0.5); None: beta1.")
    grad_clip: float | None = Field(None, description="Max gradient norm; None disables clipping.")
    ema_decay: float | None = Field(
        None, gt=0, lt=1,
        description="Keep an exponential moving average of the depth net's weights and BatchNorm "
        "statistics (torch.optim.swa_utils, not in the paper): validation scores it, and the "
        "checkpoint's depth_net is it (the trained weights are kept for resuming); None: off.",
    )
    ema_warmup: bool = Field(
        False,
        description="Grow the EMA's horizon with the steps averaged: decay min(ema_decay, (1+n)/(10+n)) "
        "after n updates (TensorFlow's num_updates rule), so a short run's average is not held "
        "back by its first, random weights; False: ema_decay from the first update.",
    )


class AugmentConfig(StrictModel):
    """Monodepth2's training augmentation (dasp.augment); on by default, as Monodepth2 trains."""

    enabled: bool = Field(True, description="Augment training windows (and flip the priors).")
    flip_probability: float = Field(0.5, ge=0, le=1, description="Chance of a horizontal flip per window.")
    jitter_probability: float = Field(0.5, ge=0, le=1, description="Chance of colour jitter per window.")
    brightness: float = Field(0.2, ge=0, le=1, description="Brightness factor drawn in 1 +- this.")
    contrast: float = Field(0.2, ge=0, le=1, description="Contrast factor drawn in 1 +- this.")
    saturation: float = Field(0.2, ge=0, le=1, description="Saturation factor drawn in 1 +- this.")
    hue: float = Field(0.1, ge=0, le=0.5, description="Hue shift drawn in +- this.")


class MethodConfig(StrictModel):
    """The whole DASP method."""

    model: ModelConfig = ModelConfig()
    loss: LossConfig = LossConfig()
    discriminator: DiscriminatorConfig = DiscriminatorConfig()
    optim: OptimConfig = OptimConfig()
    augment: AugmentConfig = AugmentConfig()
    game: GameConfig = GameConfig()

    @model_validator(mode="after")
    def _sources_in_window(self) -> "MethodConfig":
        sources = self.loss.source_frame_ids
        if sources is not None:
            bad = [i for i in sources if i == 0 or i not in self.model.frame_ids]
            if bad or not sources or sorted(set(sources)) != sources:
                raise ValueError(
                    f"loss.source_frame_ids must be sorted, unique, non-empty frames of model.frame_ids "
                    f"{self.model.frame_ids} other than 0, got {sources}"
                )
        return self

    def source_frame_ids(self) -> list[int]:
        """The frames L_self warps from: ``loss.source_frame_ids``, or every frame but the target."""
        return self.loss.source_frame_ids or [i for i in self.model.frame_ids if i != 0]

"""The DASP discriminator Phi_A (Sec. III-B): a stem, SPLB blocks, and an LSGAN patch head."""

from __future__ import annotations

import torch
from torch import nn

from dasp.config import DiscriminatorConfig
from dasp.nets.splb import SPLB

# The stem reaches 1/4 resolution; blocks after the first halve it until 1/32, the
# smallest stride every valid input (H, W divisible by 32) supports.
_STEM_STRIDE = 4
_MAX_STRIDE = 32


def normalize_depth_sequence(seq: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Divide every depth map by its own mean, removing the monocular scale (docs/DESIGN.md).

    ``seq`` is ``... x H x W`` (e.g. B x T x 1 x H x W); the mean is taken over the last two
    axes, so each frame is normalised on its own. Idempotent, and differentiable (the mean
    is not detached), so L_G's gradient is that of a scale-invariant function. ``eps``
    guards an all-zero map.
    """
    return seq / seq.mean(dim=(-2, -1), keepdim=True).clamp_min(eps)


def check_depth_sequence(depth_seq: torch.Tensor, num_frames: int) -> tuple[int, ...]:
    """The shape B, T, 1, H, W of a valid discriminator input, or a ValueError saying what is wrong."""
    if depth_seq.dim() != 5 or depth_seq.shape[2] != 1:
        raise ValueError(f"expected B x T x 1 x H x W, got {tuple(depth_seq.shape)}")
    b, t, _, h, w = depth_seq.shape
    if t != num_frames:
        raise ValueError(f"expected T = num_frames = {num_frames}, got T = {t}")
    if h % 32 or w % 32:
        raise ValueError(f"H and W must be divisible by 32, got {h}x{w}")
    return tuple(depth_seq.shape)


def build_discriminator(cfg: DiscriminatorConfig) -> nn.Module:
    """The discriminator ``cfg.kind`` names: SPLB (the paper's) or a plain PatchGAN, with
    spectral normalisation of its conv and linear weights when ``cfg.spectral_norm``."""
    net = PatchDiscriminator(cfg) if cfg.kind == "patch" else Discriminator(cfg)
    if cfg.spectral_norm:
        for module in list(net.modules()):
            if isinstance(module, (nn.Conv2d, nn.Linear)):
                nn.utils.parametrizations.spectral_norm(module)
    return net


class PatchDiscriminator(nn.Module):
    """A plain PatchGAN on depth sequences ``B x T x 1 x H x W`` -> logits ``B x 1 x h x w``.

    Table III's rows without SPLB (#1, #2) keep an adversarial branch with a plain
    discriminator: the paper's #1 (0.178 abs_rel at 60 m) is close to RNW (0.185), whose
    discriminator is this kind, and far from Monodepth2 (0.580). The T scale-normalised maps
    are stacked as channels; three 4x4 stride-2 convs (base, 2 base, 4 base channels,
    LeakyReLU 0.2, no normalisation, as :class:`Discriminator`) reach 1/8 resolution, and a
    3x3 conv gives one raw LSGAN logit per patch.
    """

    def __init__(self, cfg: DiscriminatorConfig | None = None) -> None:
        super().__init__()
        cfg = cfg if cfg is not None else DiscriminatorConfig(kind="patch")
        self.cfg = cfg
        base = cfg.base_channels
        layers, channels = [], cfg.num_frames
        for width in (base, 2 * base, 4 * base):
            layers += [nn.Conv2d(channels, width, 4, stride=2, padding=1), nn.LeakyReLU(0.2, inplace=True)]
            channels = width
        self.body = nn.Sequential(*layers)
        self.head = nn.Conv2d(channels, 1, 3, padding=1)

    def forward(self, depth_seq: torch.Tensor) -> torch.Tensor:
        b, t, _, h, w = check_depth_sequence(depth_seq, self.cfg.num_frames)
        return self.head(self.body(normalize_depth_sequence(depth_seq).reshape(b, t, h, w)))


class Discriminator(nn.Module):
    """Patch discriminator on depth sequences ``B x T x 1 x H x W`` -> logits ``B x 1 x h x w``.

    - Input: each map is scale-normalised (``normalize_depth_sequence``) inside ``forward``,
      so callers pass raw depth and D judges structure, not scale. T must equal
      ``cfg.num_frames``; H and W must be divisible by 32.
    - Stem: two 4x4 stride-2 convs (1 -> base/2 -> base channels, LeakyReLU 0.2), frame by
      frame on ``(B*T) x 1 x H x W``, to 1/4 resolution.
    - ``cfg.num_blocks`` SPLB blocks (Eqs. 9-21); before each block after the first, a 3x3
      stride-2 conv doubles the channels and halves the size (down to 1/32; deeper blocks
      keep the size), so axial attention stays cheap: at 192x640 the blocks run at 48x160,
      24x80, 12x40 and 6x20.
    - Head: the features are averaged over time (STLM has already mixed adjacent frames, and
      averaging keeps the head independent of T), then conv3x3 + LeakyReLU + conv3x3 to one
      channel. Raw logits: LSGAN (Eqs. 22-23) takes no sigmoid.
    No normalisation layers outside the attention: real and fake batches go through D
    separately, which batch statistics would leak between.
    """

    def __init__(self, cfg: DiscriminatorConfig | None = None) -> None:
        super().__init__()
        cfg = cfg if cfg is not None else DiscriminatorConfig()
        self.cfg = cfg
        base = cfg.base_channels
        act = nn.LeakyReLU(0.2, inplace=True)
        self.stem = nn.Sequential(
            nn.Conv2d(1, base // 2, 4, stride=2, padding=1),
            act,
            nn.Conv2d(base // 2, base, 4, stride=2, padding=1),
            act,
        )
        self.downs = nn.ModuleList()
        self.blocks = nn.ModuleList()
        channels, stride = base, _STEM_STRIDE
        for i in range(cfg.num_blocks):
            if i > 0 and stride < _MAX_STRIDE:
                self.downs.append(
                    nn.Sequential(nn.Conv2d(channels, 2 * channels, 3, stride=2, padding=1), act)
                )
                channels, stride = 2 * channels, 2 * stride
            else:
                self.downs.append(nn.Identity())
            self.blocks.append(
                SPLB(channels, cfg.use_stlm, cfg.use_aslm, cfg.reduction, cfg.num_heads, cfg.stlm_temporal)
            )
        self.out_channels = channels
        self.stride = stride
        self.head = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1), act, nn.Conv2d(channels, 1, 3, padding=1)
        )

    def forward(self, depth_seq: torch.Tensor) -> torch.Tensor:
        b, t, _, h, w = check_depth_sequence(depth_seq, self.cfg.num_frames)
        x = self.stem(normalize_depth_sequence(depth_seq).reshape(b * t, 1, h, w))
        for down, block in zip(self.downs, self.blocks, strict=True):
            x = block(down(x), t)
        x = x.view(b, t, *x.shape[1:]).mean(dim=1)
        return self.head(x)

"""The spatiotemporal priors learning block (SPLB, Sec. III-B) and its two modules.

- STLM, the spatial-based temporal learning module (Eqs. 9-14);
- ASLM, the axial spatial learning module (Eqs. 15-19);
- SPLB, which splits the channels between them and fuses their outputs (Eqs. 20-21).

Every module takes frames flattened into the batch, ``(B*T) x C x H x W``, frame-major
within each sequence (``x.view(B, T, C, H, W)`` recovers the sequences). Only STLM needs
``num_frames``; ASLM works frame by frame.

Convention for the asymmetric kernels: ``3x1`` is 3 rows by 1 column (it spans H),
``1x3`` spans W, as PyTorch's ``kernel_size=(kH, kW)``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dasp.nets.attention import AxialAttention


def _down(x: torch.Tensor) -> torch.Tensor:
    """Down(.) of Eqs. 11 and 16: 2x average pooling; adaptive, so odd or size-1 maps work."""
    h, w = x.shape[-2:]
    return F.adaptive_avg_pool2d(x, ((h + 1) // 2, (w + 1) // 2))


def _up(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Up(.) of Eqs. 11 and 16: bilinear back to the input size."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def _conv(cin: int, cout: int, kernel: tuple[int, int]) -> nn.Conv2d:
    """A 'same' convolution with zero padding, the paper's zeta_{k x k}."""
    return nn.Conv2d(cin, cout, kernel, padding=(kernel[0] // 2, kernel[1] // 2))


class _STLMAxis(nn.Module):
    """One arrangement of STLM (Eqs. 11-13) on a difference map F^w_t (axis "w") or F^h_t ("h").

    Horizontal: F_local = sigma(Up(conv3x1(Down(F)))), F_ms = F_local * (F + MHA_W(F)),
    F_refine = sigma(conv1x3(F_ms)). The vertical arrangement swaps 3x1 <-> 1x3 and uses MHA_H.
    The refine convolution also expands the compressed C/2r channels back to the channels
    of X_t, so that Eq. 14 can multiply them.
    """

    def __init__(self, channels: int, out_channels: int, heads: int, axis: str) -> None:
        super().__init__()
        across, along = ((3, 1), (1, 3)) if axis == "w" else ((1, 3), (3, 1))
        self.local = _conv(channels, channels, across)
        self.attn = AxialAttention(channels, heads, axis)
        self.refine = _conv(channels, out_channels, along)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        local = torch.sigmoid(_up(self.local(_down(f)), f.shape[-2:]))  # Eq. 11
        multiscale = local * (f + self.attn(f))  # Eq. 12
        return torch.sigmoid(self.refine(multiscale))  # Eq. 13


class STLM(nn.Module):
    """Spatial-based temporal learning module (Eqs. 9-14).

    X_t (``(B*T) x C x H x W``) is compressed to C/r channels by a 1x1 convolution (Eq. 9),
    then for each arrangement a in {w, h}: F^a_t = conv3x3^a(x_{t+1}) - x_t (Eq. 10), the
    axis branch of Eqs. 11-13, and F_t = (F^w_refine + F^h_refine) * X_t (Eq. 14).

    Choices where the paper is silent:
    - Eq. 9's reshape to H x C/2r x W x T (and W x C/2r x H x T) is a layout change only: a
      zero-padded 3x3 convolution of each frame computes the same values in either layout.
      We keep ``N x c x H x W`` and batch all frames, and the two arrangements differ by
      their own difference-convolution weights and their axis-specific ops (Eqs. 11-13). The
      two difference convolutions run as one conv with 2c output channels.
    - ``temporal="axial"`` is the other reading of that layout: the 3x3 convolution of Eq. 10
      runs on the (W, T) plane of each row (arrangement w) and on the (H, T) plane of each
      column (arrangement h), zero-padded in time, so x_{t+1}'s convolution also sees
      x_t and x_{t+2}. The default ``"difference"`` is the per-frame reading above; the
      study compares both on validation (docs/study/results.md).
    - T-1 differences -> T frames, and T = 1: time is padded by replication, x_{T+1} := x_T.
      So the difference of the last frame (and of the only frame when T = 1) is
      conv3x3(x_T) - x_T, exactly what every frame of a static sequence gets. A frame without
      a successor is treated as "no further motion", and STLM on T = 1 equals STLM on any
      frame of a constant sequence (tested). Frame t's output depends on frames t and t+1 only.
    """

    def __init__(self, channels: int, reduction: int = 2, heads: int = 4, temporal: str = "difference") -> None:
        super().__init__()
        if reduction < 1:
            raise ValueError(f"reduction must be >= 1, got {reduction}")
        if temporal not in ("difference", "axial"):
            raise ValueError(f"temporal must be 'difference' or 'axial', got {temporal!r}")
        self.channels = channels
        self.temporal = temporal
        self.compressed = max(1, channels // reduction)
        c = self.compressed
        self.compress = nn.Conv2d(channels, c, 1)
        if temporal == "difference":
            self.diff = _conv(c, 2 * c, (3, 3))
        else:
            self.diff_w = _conv(c, c, (3, 3))  # over (T, W), per row
            self.diff_h = _conv(c, c, (3, 3))  # over (T, H), per column
        self.horizontal = _STLMAxis(c, channels, heads, "w")
        self.vertical = _STLMAxis(c, channels, heads, "h")

    def forward(self, x: torch.Tensor, num_frames: int) -> torch.Tensor:
        n, _, h, w = x.shape
        if num_frames < 1 or n % num_frames:
            raise ValueError(f"batch {n} is not a whole number of {num_frames}-frame sequences")
        z = self.compress(x)
        seq = z.view(n // num_frames, num_frames, self.compressed, h, w)
        if self.temporal == "difference":
            successor = torch.cat([seq[:, 1:], seq[:, -1:]], dim=1).reshape_as(z)
            d_w, d_h = self.diff(successor).chunk(2, dim=1)
        else:
            d_w, d_h = self._time_conv(seq, self.diff_w, 3), self._time_conv(seq, self.diff_h, 4)
            d_w = torch.cat([d_w[:, 1:], d_w[:, -1:]], dim=1).reshape_as(z)
            d_h = torch.cat([d_h[:, 1:], d_h[:, -1:]], dim=1).reshape_as(z)
        f_w, f_h = d_w - z, d_h - z  # Eq. 10, horizontal and vertical arrangement
        return (self.horizontal(f_w) + self.vertical(f_h)) * x  # Eq. 14


    @staticmethod
    def _time_conv(seq: torch.Tensor, conv: nn.Conv2d, along: int) -> torch.Tensor:
        """``conv`` on the (T, W) planes (``along=3``: one per row) or (T, H) planes (``along=4``)
        of ``seq`` (B x T x c x H x W); returns B x T x c x H x W."""
        b, t, c, h, w = seq.shape
        if along == 3:  # rows: (B*H) x c x T x W
            planes = seq.permute(0, 3, 2, 1, 4).reshape(b * h, c, t, w)
            return conv(planes).view(b, h, c, t, w).permute(0, 3, 2, 1, 4)
        planes = seq.permute(0, 4, 2, 1, 3).reshape(b * w, c, t, h)  # columns: (B*W) x c x T x H
        return conv(planes).view(b, w, c, t, h).permute(0, 3, 2, 4, 1)


class ASLM(nn.Module):
    """Axial spatial learning module (Eqs. 15-19), frame by frame.

    F_global = MHA_W(MHA_H(X_s)) (Eq. 15); F_local = sigma(Up(conv3x1(conv1x3(Down(X_s)))))
    (Eq. 16); F_inte = F_local * (F_global + X_s) (Eq. 17, the residual the paper mentions);
    F_dire = sigma(conv3x1(GMP_W(F_inte))) + sigma(conv1x3(GMP_H(F_inte))) (Eq. 18) and
    F_s = conv3x3(F_inte) * F_dire (Eq. 19).

    Choice where the paper is silent: "global max pooling" followed by 3x1 and 1x3 kernels
    only makes sense direction-wise. GMP_W takes the max over W (an H x 1 column, for the
    3x1 conv: a vertical attention map), GMP_H the max over H (a 1 x W row, for the 1x3
    conv: a horizontal one); their sum broadcasts back to H x W.
    """

    def __init__(self, channels: int, heads: int = 4) -> None:
        super().__init__()
        self.channels = channels
        self.attn_h = AxialAttention(channels, heads, "h")
        self.attn_w = AxialAttention(channels, heads, "w")
        self.local_w = _conv(channels, channels, (1, 3))
        self.local_h = _conv(channels, channels, (3, 1))
        self.dire_v = _conv(channels, channels, (3, 1))
        self.dire_h = _conv(channels, channels, (1, 3))
        self.out = _conv(channels, channels, (3, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f_global = self.attn_w(self.attn_h(x))  # Eq. 15
        f_local = torch.sigmoid(_up(self.local_h(self.local_w(_down(x))), x.shape[-2:]))  # Eq. 16
        f_inte = f_local * (f_global + x)  # Eq. 17
        # Eq. 18
        f_dire = torch.sigmoid(self.dire_v(f_inte.amax(dim=-1, keepdim=True))) + torch.sigmoid(
            self.dire_h(f_inte.amax(dim=-2, keepdim=True))
        )
        return self.out(f_inte) * f_dire  # Eq. 19


class SPLB(nn.Module):
    """Spatiotemporal priors learning block (Eqs. 20-21).

    Both branches: X splits by channels into X_t (first half) and X_s (second half);
    Y_inte = conv3x3(F_t + F_s) (Eq. 20); Y = Concat(F_t + Y_inte, F_s + Y_inte) + X (Eq. 21).

    Choice for the ablations (Table III): with one switch off, the remaining branch takes
    the whole of X (all C channels), and Eqs. 20-21 are applied with the missing branch's
    features set to zero: Y_inte = conv3x3(F), Y = F + Y_inte + X. The block keeps its width
    and residual, and the absent module is not built (``self.stlm`` or ``self.aslm`` is None),
    so it cannot run and its parameters are not counted.
    """

    def __init__(
        self,
        channels: int,
        use_stlm: bool = True,
        use_aslm: bool = True,
        reduction: int = 2,
        heads: int = 4,
        temporal: str = "difference",
    ) -> None:
        super().__init__()
        if not (use_stlm or use_aslm):
            raise ValueError("SPLB needs use_stlm or use_aslm")
        both = use_stlm and use_aslm
        if both and channels % 2:
            raise ValueError(f"SPLB with both branches needs an even channel count, got {channels}")
        width = channels // 2 if both else channels
        self.channels = channels
        self.stlm = STLM(width, reduction, heads, temporal) if use_stlm else None
        self.aslm = ASLM(width, heads) if use_aslm else None
        self.fuse = _conv(width, width, (3, 3))

    def forward(self, x: torch.Tensor, num_frames: int) -> torch.Tensor:
        if self.stlm is not None and self.aslm is not None:
            x_t, x_s = x.chunk(2, dim=1)
            f_t = self.stlm(x_t, num_frames)
            f_s = self.aslm(x_s)
            y_inte = self.fuse(f_t + f_s)  # Eq. 20
            return torch.cat([f_t + y_inte, f_s + y_inte], dim=1) + x  # Eq. 21
        f = self.stlm(x, num_frames) if self.stlm is not None else self.aslm(x)
        return f + self.fuse(f) + x  # Eqs. 20-21 with the absent branch at zero

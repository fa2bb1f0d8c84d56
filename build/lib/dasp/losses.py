"""The losses of DASP, one module per term, combined by ``SelfSupervisedLoss`` (L_self, Eq. 8).

Every term is computed at each of the decoder's scales after upsampling the disparity to the
input resolution (Monodepth2 v2), and averaged over scales. Shapes: images B x 3 x H x W,
depths and masks B x 1 x H x W, K and T B x 4 x 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dasp import geometry
from dasp.config import LossConfig
from dasp.schedule import linear_ramp


class PhotometricLoss(nn.Module):
    """L_p (Sec. III-A): alpha * (1 - SSIM) / 2 + (1 - alpha) * |I_t - I_hat_t|, per pixel."""

    def __init__(self, alpha: float = 0.85):
        super().__init__()
        self.alpha = alpha

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        l1 = (pred - target).abs().mean(1, keepdim=True)
        ssim_term = geometry.ssim_dissimilarity(pred, target).mean(1, keepdim=True)
        return self.alpha * ssim_term + (1 - self.alpha) * l1


class SmoothnessLoss(nn.Module):
    """L_ds (Sec. III-A): edge-aware smoothness on mean-normalised disparity (Monodepth2)."""

    def forward(self, disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        disp = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
        grad_disp_x = (disp[:, :, :, :-1] - disp[:, :, :, 1:]).abs()
        grad_disp_y = (disp[:, :, :-1, :] - disp[:, :, 1:, :]).abs()
        grad_img_x = (image[:, :, :, :-1] - image[:, :, :, 1:]).abs().mean(1, keepdim=True)
        grad_img_y = (image[:, :, :-1, :] - image[:, :, 1:, :]).abs().mean(1, keepdim=True)
        return (grad_disp_x * torch.exp(-grad_img_x)).mean() + (
            grad_disp_y * torch.exp(-grad_img_y)
        ).mean()


class GeometricConsistency(nn.Module):
    """SC-Depth's D_diff (Sec. III-A, L_geom and M_s).

    D_diff = |D_t->s - D_s(p_hat_s)| / (D_t->s + D_s(p_hat_s)) lies in [0, 1] for positive
    depths; M_s = 1 - D_diff, detached, weights the photometric term.
    """

    def forward(self, computed_depth: torch.Tensor, sampled_depth: torch.Tensor) -> torch.Tensor:
        diff = (computed_depth - sampled_depth).abs() / (computed_depth + sampled_depth).clamp_min(1e-7)
        return diff.clamp(0, 1)

    @staticmethod
    def self_discovered_mask(diff: torch.Tensor) -> torch.Tensor:
        """M_s = 1 - D_diff, detached: the weight of the photometric term (SC-Depth)."""
        return (1 - diff).detach()


class ProjectionConsistencyLoss(nn.Module):
    """L_proj (the paper's 3D projection consistency loss, Eq. 7).

    || D_s(p_hat_s) K^-1 p_hat_s - T_t->s D_t(p_t) K^-1 p_t ||_2 over valid pixels.

    Deviation, on purpose: the distance is divided by the mean target depth of each image
    (detached). Photometric and geometric terms are invariant to the joint scale of depth and
    pose, so a raw metric distance would pull the whole scene towards min_depth, a degenerate
    direction the paper does not discuss. Per image the normalisation is a constant, so the
    gradient direction within an image is Eq. 7's. ``normalize=False`` gives the raw form.
    """

    def __init__(self, normalize: bool = True):
        super().__init__()
        self.normalize = normalize

    def forward(
        self,
        points_source: torch.Tensor,
        points_target_in_source: torch.Tensor,
        valid: torch.Tensor,
        target_depth: torch.Tensor,
    ) -> torch.Tensor:
        """points_*: B x 3 x H x W camera points in the source frame; valid: B x 1 x H x W."""
        dist = (points_source - points_target_in_source).norm(dim=1, keepdim=True)
        if self.normalize:
            dist = dist / target_depth.detach().mean((1, 2, 3), keepdim=True).clamp_min(1e-7)
        return (dist * valid).sum() / valid.sum().clamp_min(1.0)


class VelocityLoss(nn.Module):
    """Weak scale supervision from known ego-motion (packnet-sfm's velocity loss; not in the paper).

    mean over sources of | ||t_pred|| - ||t_gt|| | (``target="norm"``), or of ||t_pred - t_gt||
    (``"vector"``, direction too), with t the translation of T_t->s. Photometric
    and geometric terms are blind to the joint scale of depth and pose; this term fixes it to
    the metric one, so depth comes out in metres and cannot shrink to fake parallax.
    """

    def __init__(self, target: str = "norm"):
        super().__init__()
        if target not in ("norm", "vector"):
            raise ValueError(f"velocity target must be 'norm' or 'vector', got {target!r}")
        self.target = target

    def forward(self, poses: list[torch.Tensor], gt_poses: list[torch.Tensor]) -> torch.Tensor:
        """poses, gt_poses: T_t->s per source, each B x 4 x 4."""
        terms = []
        for p, g in zip(poses, gt_poses, strict=True):
            t, t_gt = p[:, :3, 3], g[:, :3, 3]
            if self.target == "norm":
                terms.append((t.norm(dim=1) - t_gt.norm(dim=1)).abs().mean())
            else:
                terms.append((t - t_gt).norm(dim=1).mean())
        return torch.stack(terms).mean()


def lsgan_d_loss(real_logits: torch.Tensor, fake_logits: torch.Tensor) -> torch.Tensor:
    """L_D (Eq. 22): 1/2 E[(D(day) - 1)^2] + 1/2 E[D(night)^2]."""
    return 0.5 * ((real_logits - 1) ** 2).mean() + 0.5 * (fake_logits**2).mean()


def lsgan_g_loss(fake_logits: torch.Tensor) -> torch.Tensor:
    """L_G (Eq. 23): 1/2 E[(D(night) - 1)^2]."""
    return 0.5 * ((fake_logits - 1) ** 2).mean()


@dataclass
class ViewInputs:
    """What L_self needs for one target frame and its source frames, at full resolution."""

    target: torch.Tensor  # B x 3 x H x W
    sources: list[torch.Tensor]  # each B x 3 x H x W
    target_disps: list[torch.Tensor]  # one per scale, B x 1 x h x w, finest first
    source_disps: list[list[torch.Tensor]] | None  # [source][scale]; None when no loss needs them
    poses: list[torch.Tensor]  # T_t->s per source, B x 4 x 4
    K: torch.Tensor  # B x 4 x 4
    inv_K: torch.Tensor  # B x 4 x 4


class SelfSupervisedLoss(nn.Module):
    """L_self (Eq. 8) = l1 * L_p (x) M_s + l2 * L_ds + l3 * L_geom + l4 * L_proj.

    Source-frame depth is used only by L_geom (with M_s) and L_proj; with both off (Monodepth2's
    loss) ``source_disps`` may be None.

    Geometric consistency and 3D projection are both zero for a flat depth map with no
    motion; measured here, from random weights they pull the depth net to exactly that within
    ~50 steps (the smoothness term falls to 0), while the photometric term alone keeps
    structure. ``consistency_warmup_steps`` ramps lambda_3 and lambda_4 in (the paper is silent
    on it and starts from an ImageNet encoder).

    Per pixel, the photometric error is the minimum over source frames (Monodepth2), the
    auto-mask keeps pixels whose warped error beats the unwarped one, and M_s is taken from
    the source frame that won the minimum. The paper is silent on how M_s meets the
    minimum; weighting before the minimum would favour inconsistent sources, so we weight after.
    """

    def __init__(self, cfg: LossConfig, min_depth: float = 0.1, max_depth: float = 100.0):
        super().__init__()
        self.cfg = cfg
        self.min_depth = min_depth
        self.max_depth = max_depth
        self.photometric = PhotometricLoss(cfg.ssim_alpha)
        self.smoothness = SmoothnessLoss()
        self.geometric = GeometricConsistency()
        self.projection = ProjectionConsistencyLoss(normalize=cfg.proj_normalize)

    def _depth(self, disp: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        disp = F.interpolate(disp, size, mode="bilinear", align_corners=False)
        return geometry.disp_to_depth(disp, self.min_depth, self.max_depth)[1]

    def consistency_scale(self, step: int | None) -> float:
        """Factor on lambda_3 and lambda_4 at ``step`` (linear ramp; 1 without warm-up)."""
        return linear_ramp(step, self.cfg.consistency_warmup_steps)

    def forward(self, views: ViewInputs, step: int | None = None) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        ramp = self.consistency_scale(step)
        size = views.target.shape[-2:]
        num_scales = len(views.target_disps)
        terms = {k: views.target.new_zeros(()) for k in ("photo", "smooth", "geom", "proj")}
        for scale in range(num_scales):
            target_depth = self._depth(views.target_disps[scale], size)
            errors, masks, geoms, projs, valids = [], [], [], [], []
            for src_idx, source in enumerate(views.sources):
                source_depth = None
                if cfg.use_geom or cfg.use_proj:
                    source_depth = self._depth(views.source_disps[src_idx][scale], size)
                warped = geometry.warp(
                    source, source_depth, target_depth, views.K, views.inv_K, views.poses[src_idx]
                )
                valid = warped.valid_mask.float()
                errors.append(self.photometric(warped.image, views.target))
                if cfg.use_geom:
                    diff = self.geometric(warped.computed_depth, warped.sampled_depth)
                    geoms.append((diff * valid).sum() / valid.sum().clamp_min(1.0))
                    masks.append(GeometricConsistency.self_discovered_mask(diff))
                else:
                    masks.append(torch.ones_like(valid))
                if cfg.use_proj:
                    # proj_trains_pose false: the same reprojection with the pose held fixed.
                    at = warped if cfg.proj_trains_pose else geometry.warp(
                        source, source_depth, target_depth, views.K, views.inv_K, views.poses[src_idx].detach()
                    )
                    projs.append(
                        self.projection(at.points_src_cam, at.points_tgt_in_src, valid, target_depth)
                    )
                valids.append(valid)
            reprojection = torch.cat(errors, 1)
            weights = torch.cat(masks, 1)
            if cfg.use_automask:
                identity = torch.cat([self.photometric(s, views.target) for s in views.sources], 1)
                # Monodepth2's tie-breaking noise, so static pixels are not chosen by accident.
                identity = identity + torch.randn_like(identity) * 1e-5
                combined = torch.cat([identity, reprojection], 1)
            else:
                combined = reprojection
            best, best_idx = combined.min(1, keepdim=True)
            num_identity = combined.shape[1] - reprojection.shape[1]
            from_warp = best_idx >= num_identity
            chosen_weight = torch.gather(weights, 1, (best_idx - num_identity).clamp_min(0))
            # As Monodepth2: the mean over all pixels, auto-masked ones contributing their
            # (gradient-free) identity error, so that masking a pixel is never a reward.
            photo = torch.where(from_warp, best * chosen_weight, best)
            terms["photo"] = terms["photo"] + photo.mean()
            disp_full = views.target_disps[scale]
            image_at_scale = F.interpolate(
                views.target, disp_full.shape[-2:], mode="bilinear", align_corners=False
            )
            terms["smooth"] = terms["smooth"] + self.smoothness(disp_full, image_at_scale) / (2**scale)
            if geoms:
                terms["geom"] = terms["geom"] + torch.stack(geoms).mean()
            if projs:
                terms["proj"] = terms["proj"] + torch.stack(projs).mean()
        terms = {k: v / num_scales for k, v in terms.items()}
        total = (
            cfg.lambda_photo * terms["photo"]
            + cfg.lambda_smooth * terms["smooth"]
            + (ramp * cfg.lambda_geom * terms["geom"] if cfg.use_geom else 0.0)
            + (ramp * cfg.lambda_proj * terms["proj"] if cfg.use_proj else 0.0)
        )
        out = {"loss_self": total, "loss_photo": terms["photo"], "loss_smooth": terms["smooth"]}
        if cfg.use_geom:
            out["loss_geom"] = terms["geom"]
        if cfg.use_proj:
            out["loss_proj"] = terms["proj"]
        return out

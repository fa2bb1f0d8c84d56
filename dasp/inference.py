"""Single-frame inference and ONNX export. The discriminator, pose net and teacher are
training-only (docs/DESIGN.md), so only the depth net is loaded and exported."""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from dasp.config import MethodConfig
from dasp.geometry import disp_to_depth
from dasp.monodepth2 import load_monodepth2
from dasp.nets.depth_net import DepthNet
from dasp.torch_file import CheckpointError, check_state_dict, load_torch_file

CHECKPOINT_FORMAT = "dasp-checkpoint-v1"


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class DepthPredictor:
    """Relative (scale-ambiguous) depth and disparity for a batch of single frames.

    Images are resized (bilinear) to the model's training size when it is known, predicted
    there as in evaluation, and the disparity resized back (bilinear, as Monodepth2's
    ``test_simple``); depth is ``disp_to_depth`` of that disparity.
    """

    def __init__(
        self,
        depth_net: DepthNet,
        min_depth: float,
        max_depth: float,
        device=None,
        height: int | None = None,
        width: int | None = None,
        metric: bool = False,
    ):
        self.device = torch.device(device) if device is not None else default_device()
        self.metric = metric  # trained with metric supervision (the velocity term): depth in metres
        self.depth_net = depth_net.to(self.device).eval()
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)
        self.height = height if height is not None else depth_net.height
        self.width = width if width is not None else depth_net.width

    @classmethod
    def from_depth_net(
        cls, depth_net: DepthNet, min_depth: float, max_depth: float, device=None
    ) -> "DepthPredictor":
        return cls(depth_net, min_depth, max_depth, device)

    @classmethod
    def load(cls, path: str, device=None) -> "DepthPredictor":
        """From a checkpoint file, a folder holding ``checkpoint.pt``, or a Monodepth2 folder."""
        p = Path(path)
        if p.is_dir():
            if (p / "checkpoint.pt").exists():
                return cls.from_checkpoint(str(p / "checkpoint.pt"), device)
            return cls.from_monodepth2(str(p), device)
        return cls.from_checkpoint(str(p), device)

    @classmethod
    def from_checkpoint(cls, path: str, device=None) -> "DepthPredictor":
        """From a ``torch.save``d dict with ``format`` = "dasp-checkpoint-v1", ``method_config``
        (a MethodConfig dict) and ``depth_net`` (its state dict); other entries are ignored."""
        ckpt = load_torch_file(path, f"a {CHECKPOINT_FORMAT} file written by dasp train")
        return cls.from_state(ckpt, device, source=str(path))

    @classmethod
    def from_state(cls, ckpt: dict, device=None, source: str = "<checkpoint>") -> "DepthPredictor":
        """From an already loaded checkpoint dict."""
        path = source
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
            raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint (format: {found!r})")
        for key in ("method_config", "depth_net"):
            if key not in ckpt:
                raise CheckpointError(f"{path} lacks the entry {key!r}")
        cfg = MethodConfig.model_validate(ckpt["method_config"])
        # The ImageNet file only initialises training; the checkpoint holds every weight.
        model_cfg = cfg.model.model_copy(update={"imagenet_weights": None})
        net = DepthNet.from_config(model_cfg)
        check_state_dict(net, ckpt["depth_net"], path)
        net.load_state_dict(ckpt["depth_net"])
        return cls(net, cfg.model.min_depth, cfg.model.max_depth, device, metric=cfg.loss.lambda_velocity > 0)

    def as_module(self) -> nn.Module:
        """An ``nn.Module`` images B x 3 x H x W -> relative depth B x 1 x H x W (for MLflow)."""
        return DepthModule(self.depth_net, self.min_depth, self.max_depth).eval()

    @classmethod
    def from_monodepth2(
        cls, folder: str, device=None, min_depth: float = 0.1, max_depth: float = 100.0
    ) -> "DepthPredictor":
        """From the four Monodepth2 release files (its depth range is 0.1-100)."""
        depth_net, _ = load_monodepth2(folder)
        return cls(depth_net, min_depth, max_depth, device)

    @torch.no_grad()
    def __call__(
        self, images: torch.Tensor, at_input_size: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``images`` B x 3 x H x W in [0, 1] -> (depth, disp), each B x 1 x H x W (or at the
        model's size when ``at_input_size`` is False). ``disp`` is the scaled disparity 1/depth."""
        images = images.to(self.device, torch.float32)
        h, w = images.shape[-2:]
        size = (self.height, self.width) if self.height and self.width else (h, w)
        if size[0] % 32 or size[1] % 32:
            raise ValueError(f"the depth net needs a size divisible by 32, got {size[0]}x{size[1]}")
        x = (
            images
            if size == (h, w)
            else F.interpolate(images, size=size, mode="bilinear", align_corners=False)
        )
        disp = self.depth_net(x)[0]
        if at_input_size and disp.shape[-2:] != (h, w):
            disp = F.interpolate(disp, size=(h, w), mode="bilinear", align_corners=False)
        scaled_disp, depth = disp_to_depth(disp, self.min_depth, self.max_depth)
        return depth, scaled_disp


class DepthModule(nn.Module):
    """The depth net with its disparity-to-depth conversion, as one servable module."""

    def __init__(self, depth_net: DepthNet, min_depth: float, max_depth: float):
        super().__init__()
        self.depth_net = depth_net
        self.min_depth = min_depth
        self.max_depth = max_depth

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return disp_to_depth(self.depth_net(images)[0], self.min_depth, self.max_depth)[1]


class _FinestDisparity(nn.Module):
    def __init__(self, depth_net: DepthNet):
        super().__init__()
        self.depth_net = depth_net

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.depth_net(images)[0]


def export_onnx(depth_net: DepthNet, path: str, height: int, width: int, opset: int = 17,
                dynamic: bool = True) -> str:
    """Export the finest sigmoid disparity (input ``image`` 1 x 3 x H x W in [0, 1], output
    ``disp`` 1 x 1 x H x W, batch dynamic unless ``dynamic`` is False) with the TorchScript-based
    exporter, on the CPU."""
    net = _FinestDisparity(depth_net).cpu().eval()
    dummy = torch.rand(1, 3, height, width)
    with torch.no_grad(), warnings.catch_warnings():
        # The torch.export-based exporter needs onnxscript; the TorchScript one warns that
        # it is deprecated and that Slice steps are not constant-folded, both harmless here.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.filterwarnings("ignore", message="Constant folding")
        torch.onnx.export(
            net,
            (dummy,),
            path,
            input_names=["image"],
            output_names=["disp"],
            dynamic_axes={"image": {0: "batch"}, "disp": {0: "batch"}} if dynamic else None,
            opset_version=opset,
            dynamo=False,
        )
    return path


def onnx_parity(depth_net: DepthNet, path: str, images: torch.Tensor) -> float:
    """Max |ONNX - eager| of the finest disparity on ``images``. Runs ONNX Runtime when it
    imports, and onnx's reference evaluator otherwise."""
    net = _FinestDisparity(depth_net).cpu().eval()
    x = images.detach().cpu().float()
    with torch.no_grad():
        eager = net(x).numpy()
    try:
        import onnxruntime as ort

        session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        onnx_out = session.run(["disp"], {"image": x.numpy()})[0]
    except ImportError:
        from onnx.reference import ReferenceEvaluator

        onnx_out = ReferenceEvaluator(path).run(None, {"image": x.numpy()})[0]
    return float(abs(onnx_out - eager).max())


def export_torchscript(depth_net: DepthNet, path: str, height: int, width: int) -> str:
    """The finest disparity as a traced TorchScript module (``torch.jit.load``; any batch)."""
    net = _FinestDisparity(depth_net).cpu().eval()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript is in maintenance in torch 2.x
        traced = torch.jit.trace(net, torch.rand(1, 3, height, width))
    traced.save(path)
    return path


def export_pt2(depth_net: DepthNet, path: str, height: int, width: int, dynamic: bool = True) -> str:
    """The finest disparity as a ``torch.export`` program (``torch.export.load``), batch dynamic
    (2 or more: torch.export specialises a size of 1) unless ``dynamic`` is False."""
    net = _FinestDisparity(depth_net).cpu().eval()
    example = torch.rand(2 if dynamic else 1, 3, height, width)
    shapes = {"images": {0: torch.export.Dim("batch", min=1, max=1024)}} if dynamic else None
    with torch.no_grad():
        program = torch.export.export(net, (example,), dynamic_shapes=shapes)
    torch.export.save(program, path)
    return path


def export_depth_net(depth_net: DepthNet, path: str, fmt: str, height: int, width: int,
                     dynamic: bool = False) -> float:
    """Write the depth net's finest disparity as ``fmt`` (onnx | torchscript | pt2) and return
    the max |exported - eager| on random images (two where the batch is dynamic)."""
    if height % 32 or width % 32:
        raise ValueError(f"the depth net needs a size divisible by 32, got {height}x{width}")
    images = torch.rand(2 if dynamic or fmt == "torchscript" else 1, 3, height, width,
                        generator=torch.Generator().manual_seed(0))
    if fmt == "onnx":
        export_onnx(depth_net, path, height, width, dynamic=dynamic)
        return onnx_parity(depth_net, path, images)
    net = _FinestDisparity(depth_net).cpu().eval()
    with torch.no_grad():
        eager = net(images)
        if fmt == "torchscript":
            export_torchscript(depth_net, path, height, width)
            exported = torch.jit.load(path)(images)
        elif fmt == "pt2":
            export_pt2(depth_net, path, height, width, dynamic=dynamic)
            exported = torch.export.load(path).module()(images)
        else:
            raise ValueError(f"export format {fmt!r}: expected onnx, torchscript or pt2")
    return float((exported - eager).abs().max())

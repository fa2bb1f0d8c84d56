"""Read and write the four Monodepth2 release files, so that a public model can be the teacher.

A Monodepth2 model folder holds ``encoder.pth`` (the depth encoder's state dict plus the
entries ``height``, ``width`` and ``use_stereo``), ``depth.pth``, ``pose_encoder.pth`` and
``pose.pth``. Loading is strict: a key that is missing, unexpected or of the wrong shape is
an error naming the file.
"""

from __future__ import annotations

import os

import torch
import torch.nn as nn

from dasp.nets.depth_decoder import DepthDecoder
from dasp.nets.depth_net import DepthNet, PoseNet
from dasp.nets.encoder import ResnetEncoder
from dasp.nets.pose_decoder import PoseDecoder
from dasp.torch_file import CheckpointError, check_state_dict, load_torch_file

FILES = ("encoder.pth", "depth.pth", "pose_encoder.pth", "pose.pth")
# Entries of encoder.pth that are not tensors of the encoder.
ENCODER_EXTRAS = ("height", "width", "use_stereo")


def _load_file(folder: str, name: str) -> dict:
    path = os.path.join(folder, name)
    if not os.path.isfile(path):
        raise CheckpointError(
            f"Monodepth2 folder {folder!r} has no {name} (needs {', '.join(FILES)})"
        )
    return load_torch_file(path, f"the Monodepth2 release file {name}")


def _num_layers(state: dict, source_name: str) -> int:
    """ResNet-50 blocks are bottlenecks (conv3); ResNet-18's are not."""
    if "encoder.conv1.weight" not in state:
        raise CheckpointError(
            f"{source_name} has no encoder.conv1.weight: not a Monodepth2 ResNet encoder"
        )
    return 50 if "encoder.layer1.0.conv3.weight" in state else 18


def _load_strict(module: nn.Module, state: dict, source_name: str) -> None:
    check_state_dict(module, state, source_name)
    module.load_state_dict(state)


def load_monodepth2(folder: str) -> tuple[DepthNet, PoseNet]:
    """(depth_net, pose_net) from a folder of Monodepth2 release files, in eval mode.

    ``depth_net.height`` and ``depth_net.width`` are the training size stored in encoder.pth.
    """
    enc_path = os.path.join(folder, "encoder.pth")
    enc_state = dict(_load_file(folder, "encoder.pth"))
    extras = {k: enc_state.pop(k) for k in ENCODER_EXTRAS if k in enc_state}
    encoder = ResnetEncoder(_num_layers(enc_state, enc_path), 1)
    _load_strict(encoder, enc_state, enc_path)
    decoder = DepthDecoder(encoder.num_ch_enc)
    _load_strict(decoder, _load_file(folder, "depth.pth"), os.path.join(folder, "depth.pth"))
    depth_net = DepthNet(encoder, decoder)
    if "height" in extras and "width" in extras:
        depth_net.height, depth_net.width = int(extras["height"]), int(extras["width"])

    pose_enc_path = os.path.join(folder, "pose_encoder.pth")
    pose_enc_state = _load_file(folder, "pose_encoder.pth")
    pose_encoder = ResnetEncoder(_num_layers(pose_enc_state, pose_enc_path), 2)
    _load_strict(pose_encoder, pose_enc_state, pose_enc_path)
    pose_decoder = PoseDecoder(
        pose_encoder.num_ch_enc, num_input_features=1, num_frames_to_predict_for=2
    )
    _load_strict(pose_decoder, _load_file(folder, "pose.pth"), os.path.join(folder, "pose.pth"))
    pose_net = PoseNet(pose_encoder, pose_decoder)
    return depth_net.eval(), pose_net.eval()


def save_monodepth2(
    folder: str, depth_net: DepthNet, pose_net: PoseNet, height: int, width: int
) -> None:
    """Write the four Monodepth2 files; ``use_stereo`` is False (a monocular model)."""
    os.makedirs(folder, exist_ok=True)
    enc_state = dict(depth_net.encoder.state_dict())
    enc_state.update(height=int(height), width=int(width), use_stereo=False)
    torch.save(enc_state, os.path.join(folder, "encoder.pth"))
    torch.save(depth_net.decoder.state_dict(), os.path.join(folder, "depth.pth"))
    torch.save(pose_net.encoder.state_dict(), os.path.join(folder, "pose_encoder.pth"))
    torch.save(pose_net.decoder.state_dict(), os.path.join(folder, "pose.pth"))

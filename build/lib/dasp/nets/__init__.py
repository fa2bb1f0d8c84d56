"""Networks: Monodepth2-shaped depth and pose nets, and the SPLB discriminator's parts."""

from dasp.nets.depth_decoder import DepthDecoder
from dasp.nets.depth_net import DepthNet, PoseNet
from dasp.nets.encoder import ResnetEncoder
from dasp.nets.pose_decoder import PoseDecoder

__all__ = ["DepthDecoder", "DepthNet", "PoseDecoder", "PoseNet", "ResnetEncoder"]

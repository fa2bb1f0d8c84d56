"""`dasp info`: versions, devices and config paths."""

from __future__ import annotations

import importlib.metadata as md
import platform
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("info", help="Show versions, devices and config paths.")
    p.set_defaults(func=run)


def run(args) -> int:
    import torch

    from dasp import __version__

    print(f"dasp {__version__} on Python {platform.python_version()} ({platform.machine()})")
    for pkg in ["torch", "torchvision", "ray", "webdataset", "fsspec", "s3fs", "mlflow", "pydantic"]:
        try:
            print(f"  {pkg:<12} {md.version(pkg)}")
        except md.PackageNotFoundError:
            print(f"  {pkg:<12} (not installed)")
    cuda = torch.cuda.is_available()
    print(f"devices: cpu ({torch.get_num_threads()} threads)"
          + (f", cuda x{torch.cuda.device_count()} ({torch.cuda.get_device_name(0)})" if cuda else ""))
    configs = Path(__file__).resolve().parents[2] / "jobs" / "configs"
    print(f"configs: {configs}")
    for f in sorted(configs.glob("*.yaml")):
        print(f"  {f.name}")
    return 0

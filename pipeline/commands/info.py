"""`dasp info`: versions, devices and config paths."""

from __future__ import annotations

import importlib.metadata as md
import os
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
    from pipeline.config import JobConfig
    from pipeline.tracking.redact import redact_text

    defaults = JobConfig()
    print("where runs go (unless a config or override says otherwise):")
    print(f"  MLflow tracking URI  {redact_text(defaults.tracking.tracking_uri)}"
          + ("  (from $MLFLOW_TRACKING_URI)" if os.environ.get("MLFLOW_TRACKING_URI") else "  (built-in default)"))
    print(f"  Ray cluster          {os.environ.get('RAY_ADDRESS') or 'a local Ray started per command ($RAY_ADDRESS unset)'}")
    endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
    print(f"  S3 endpoint          {endpoint or 'AWS default ($AWS_ENDPOINT_URL unset)'}")
    print(f"  training runs        {Path(defaults.train.storage_path).resolve()} (train.storage_path)")
    configs = Path(__file__).resolve().parents[2] / "jobs" / "configs"
    print(f"configs: {configs}")
    for f in sorted(configs.glob("*.yaml")):
        print(f"  {f.name}")
    return 0

"""DASP: self-supervised nighttime monocular depth with spatiotemporal priors (pure PyTorch)."""

__version__ = "0.1.0"

__all__ = ["__version__", "load_monodepth2"]


def __getattr__(name):
    # Lazy, so that `import dasp` stays cheap for the CLI and config validation.
    if name == "load_monodepth2":
        from dasp.monodepth2 import load_monodepth2

        return load_monodepth2
    raise AttributeError(name)

"""Ray job entry point: `python jobs/data.py --config X.yaml --out URL [--overwrite] [key=value ...]`.

Generates the synthetic window dataset (pipeline.sources.synthetic.SyntheticConfig, which
holds no output location) at ``--out``: a local path or s3://bucket/prefix/synthetic.
``dasp submit data`` runs this.
"""

import argparse
import sys

from pipeline.config import ConfigError, load_config
from pipeline.overrides import OverrideError
from pipeline.sources.synthetic import SyntheticConfig, generate_dataset


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jobs/data.py", description=__doc__)
    parser.add_argument("--config", help="SyntheticConfig YAML; defaults apply without one.")
    parser.add_argument("--out", required=True, help="Output dataset URL (local path or s3://).")
    parser.add_argument("--overwrite", action="store_true", help="Replace an existing dataset.")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    parser.add_argument("overrides", nargs="*", help="key.sub=value overrides.")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(SyntheticConfig, args.config, args.overrides)
    except (ConfigError, OverrideError) as err:
        print(f"jobs/data.py: {err}", file=sys.stderr)
        return 2
    out = args.out
    print(f"generating synthetic dataset at {out}", flush=True)
    info = generate_dataset(cfg, out, overwrite=args.overwrite, progress=args.progress)
    print(f"dataset written: {out} ({info.get('num_samples')} windows: {info.get('samples')})",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Ray job entry point: `python jobs/data.py [--config X.yaml] --out URL [--overwrite] [key=value ...]`
(`dasp data synth`: the synthetic window dataset at ``--out``, a local path or s3://...)."""

import sys

from pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["data", "synth", *sys.argv[1:]]))

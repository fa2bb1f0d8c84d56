"""Ray job entry point: `python jobs/tune.py --config jobs/configs/tune.yaml [--resume] [key=value ...]`."""

import sys

from pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["tune", *sys.argv[1:]]))

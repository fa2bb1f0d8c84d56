"""Ray job entry point: `python jobs/train.py --config jobs/configs/X.yaml [key=value ...]`."""

import sys

from pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))

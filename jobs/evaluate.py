"""Ray job entry point: `python jobs/evaluate.py --checkpoint C --data URL [--config X.yaml]`."""

import sys

from pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["eval", *sys.argv[1:]]))

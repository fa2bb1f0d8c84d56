"""Ray job entry point: `python jobs/teacher.py --config jobs/configs/teacher.yaml [key=value ...]`."""

import sys

from pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["teacher", *sys.argv[1:]]))

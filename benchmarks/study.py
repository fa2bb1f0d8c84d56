"""The quality study (issue 9), as a script: ``python benchmarks/study.py --config
benchmarks/studies/small.yaml [--rerun] [--report-only] [key=value ...]``.

A thin wrapper: the harness is ``pipeline/study.py`` (also ``dasp study``), importable as
``from pipeline.study import StudyConfig, run_study`` (the report: ``pipeline.study_report``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.study import (  # noqa: E402,F401
    RowConfig,
    StudyConfig,
    load_study_config,
    main,
    run_study,
)
from pipeline.study_report import write_report  # noqa: E402,F401

if __name__ == "__main__":
    sys.exit(main())

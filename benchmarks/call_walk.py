"""The walk of ``dasp train``'s ``train(job)`` to the first ``training_step``: which project files it
enters, how often it comes back to one already visited, and which it visits most.

Traced, not read: ``sys.setprofile`` records every call of a project function in an
in-process night_baseline run (``train.num_workers=0``, the demo's recipe at 64x96, launched by
``pipeline.cli.main``) from the driver's ``train(job)`` until ``dasp.step.training_step`` is
first called; what runs while a module is imported (its body, a lazy import's work) is left
out. A *stay* is a run of consecutive calls in one file;
a *return* is a stay in a file the walk has been in before. Run it against two checkouts to
compare layouts (``PYTHONPATH=<checkout> python benchmarks/call_walk.py --data DIR``); the data
is any window dataset with night train and val shards (``dasp data synth``, or a tiny
quickstart's ``data``). Writes ``results/call_walk.json``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
from pathlib import Path


class _Reached(BaseException):
    """Raised at the first training_step: the walk ends there (BaseException: no handler keeps it)."""


def _importing(frame, top) -> bool:
    """Whether ``frame`` runs inside a module's import-time body (a lazy import's work) below ``top``."""
    while frame is not None and frame is not top:
        if frame.f_code.co_name == "<module>":
            return True
        frame = frame.f_back
    return False


def walk(data: str, root: Path) -> list[str]:
    """The project files of every Python call, in order, until the first training_step."""
    import pipeline.cli

    project = str(root)
    calls: list[str] = []
    driver = None  # the frame of train(job), once the CLI has called it

    def profile(frame, event, _arg):
        nonlocal driver
        if event != "call":
            return
        code, path = frame.f_code, frame.f_code.co_filename
        if not path.startswith(project) or "/.venv/" in path or "/benchmarks/" in path:
            return  # a library: not a step of the walk
        if driver is None:  # the walk starts at the driver, train(job), as the CLI calls it
            if not (code.co_name == "train" and "pipeline/train" in path):
                return
            driver = frame
        elif _importing(frame, driver):
            return  # a module's import-time work (a lazy import's)
        calls.append(str(Path(path).relative_to(project)))
        if code.co_name == "training_step" and path.endswith("dasp/step.py"):
            raise _Reached

    with tempfile.TemporaryDirectory() as tmp:
        argv = ["train", "--config", str(root / "jobs/configs/demo.yaml"), "--stage", "night_baseline",
                f"data.windows_url={data}", "method.model.height=64", "method.model.width=96",
                "train.num_workers=0", "train.max_steps=1", f"train.storage_path={tmp}/runs",
                f"tracking.tracking_uri=sqlite:///{tmp}/mlflow.db", "name=call-walk"]
        sys.setprofile(profile)
        try:
            code = pipeline.cli.main(argv)
        except _Reached:
            return calls
        finally:
            sys.setprofile(None)
    raise SystemExit(f"the run ended (exit {code}) before its first training_step: see its error above")


def summarise(calls: list[str]) -> dict:
    stays = [f for i, f in enumerate(calls) if i == 0 or calls[i - 1] != f]
    seen: set[str] = set()
    returns = 0
    for f in stays:
        returns += f in seen
        seen.add(f)
    visits = collections.Counter(stays)
    return {"files": len(seen), "pipeline_files": sum(f.startswith("pipeline/") for f in seen),
            "stays": len(stays), "returns": returns, "calls": len(calls),
            "most_visited": dict(visits.most_common(8))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a window dataset (night train and val shards)")
    parser.add_argument("--label", default="this checkout")
    parser.add_argument("--out", default=None, help="JSON to merge the result into (default results/call_walk.json)")
    args = parser.parse_args()
    import pipeline

    root = Path(pipeline.__file__).resolve().parents[1]
    result = summarise(walk(args.data, root))
    out = Path(args.out or Path(__file__).resolve().parent / "results" / "call_walk.json")
    merged = json.loads(out.read_text()) if out.exists() else {}
    merged[args.label] = result
    out.write_text(json.dumps(merged, indent=1) + "\n")
    print(json.dumps({args.label: result}, indent=1))


if __name__ == "__main__":
    main()

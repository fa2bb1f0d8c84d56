"""Two or more searches at equal training steps (issue: PBT against ASHA+TPE): each search's
best validation objective once it had spent as many steps as the cheapest of them, from the
``progress`` curve that ``dasp tune`` writes into its ``trials.json``, and one figure with every
curve.

Usage: .venv/bin/python benchmarks/compare_searches.py NAME=TRIALS_JSON [NAME=TRIALS_JSON ...]
       --out docs/search/pbt_vs_asha.png [--json docs/search/pbt_vs_asha.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from pipeline.tune.report import best_at, plot_progress  # noqa: E402


def compare(searches: dict[str, dict]) -> dict:
    """Each search's best at the smallest total budget any of them spent; a search whose
    report has no progress curve (written before it was kept) is an error naming it."""
    for name, data in searches.items():
        if not data.get("progress"):
            raise SystemExit(f"{name}: its trials.json has no progress curve; rebuild it with dasp tune --report-only")
    budget = min(data["progress"][-1]["training_steps"] for data in searches.values())
    return {"equal_training_steps": budget,
            "searches": {name: {"at_equal_steps": best_at(data["progress"], budget),
                                "at_end": data["progress"][-1]} for name, data in searches.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("searches", nargs="+", help="NAME=path/to/trials.json")
    ap.add_argument("--out", required=True, help="the figure (PNG)")
    ap.add_argument("--json", help="also write the comparison here")
    args = ap.parse_args(argv)
    searches, steps = {}, set()
    for spec in args.searches:
        name, sep, path = spec.partition("=")
        if not sep:
            raise SystemExit(f"{spec!r}: expected NAME=path/to/trials.json")
        with open(path) as f:
            searches[name] = json.load(f)
        steps.add(searches[name]["steps"])
    if len(steps) != 1:
        raise SystemExit(f"the searches train different full budgets ({sorted(steps)} steps): not comparable")
    result = compare(searches)
    plot_progress({n: d["progress"] for n, d in searches.items()}, steps.pop(), args.out)
    for name, r in result["searches"].items():
        eq = r["at_equal_steps"]
        print(f"{name}: best {eq['best']:.4f} ({eq['best_trial']}) at {result['equal_training_steps']} steps; "
              f"{r['at_end']['best']:.4f} at its end ({r['at_end']['training_steps']} steps)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

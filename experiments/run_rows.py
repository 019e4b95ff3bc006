"""One markdown row per finished run folder: the final test numbers, the takeover rate over
training and the training violations, then the mean ± population std of the numeric columns.

    python experiments/run_rows.py RUN_DIR [RUN_DIR ...] [--window 5000] [--json OUT]

Columns: test success, safe success, cost per episode, off-road, crash and pinned rates (the
final evaluation, ``eval.json``), the takeover share of all env steps and of the first / last
``--window`` env steps (``metrics.csv``: takeover steps over steps, by the episodes that end in
the window), the takeover steps (the labels a copilot gave), the training safety violations and
the wall-clock minutes (``summary.json``). A folder without ``summary.json`` or that was
interrupted is listed as unfinished.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root

from experiments.common.tables import load_summary, read_json

#: (header, how a row's value is got, format)
COLUMNS = (
    ("test success", lambda r: r["test"]["success_rate"], ".2f"),
    ("safe success", lambda r: r["test"]["safe_success_rate"], ".2f"),
    ("cost / episode", lambda r: r["test"]["mean_cost"], ".2f"),
    ("off-road", lambda r: r["test"]["out_of_road_rate"], ".2f"),
    ("crash", lambda r: r["test"]["crash_rate"], ".2f"),
    ("pinned", lambda r: r["test"]["pinned_rate"], ".2f"),
    ("takeover", lambda r: r["summary"]["takeover_rate"], ".1%"),
    ("takeover, first window", lambda r: r["first"], ".2f"),
    ("takeover, last window", lambda r: r["last"], ".2f"),
    ("labels (takeover steps)", lambda r: r["summary"]["takeover_steps"], ",.0f"),
    ("training violations", lambda r: r["summary"]["total_safety_violations"], ".0f"),
    ("wall-clock (min)", lambda r: r["summary"]["wall_min"], ".1f"),
)


def window_rates(metrics_csv: str, window: int) -> tuple[float, float]:
    """Takeover steps over env steps of the episodes ending in the first ``window`` env steps
    and of those ending in the last ``window`` (``nan`` where no episode does)."""
    with open(metrics_csv) as f:
        rows = [r for r in csv.DictReader(f) if r.get("length")]
    end = max(int(r["env_steps"]) for r in rows)

    def rate(keep) -> float:
        picked = [r for r in rows if keep(int(r["env_steps"]))]
        steps = sum(int(r["length"]) for r in picked)
        return sum(float(r["takeover_steps"]) for r in picked) / steps if steps else float("nan")

    return rate(lambda s: s <= window), rate(lambda s: s > end - window)


def run_record(run_dir: str, window: int):
    """The row's values of a finished run, or ``None``."""
    summary, evals = load_summary(run_dir), read_json(os.path.join(run_dir, "eval.json"))
    if summary is None or not evals or not evals.get("final"):
        return None
    first, last = window_rates(os.path.join(run_dir, "metrics.csv"), window)
    return {"summary": summary, "test": evals["final"], "first": first, "last": last}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--window", type=int, default=5000, help="env steps of the first / last takeover window")
    p.add_argument("--json", default="", help="also write the values here")
    args = p.parse_args(argv)
    print("| run | " + " | ".join(h for h, _, _ in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    values, out = [], {}
    for run_dir in args.runs:
        rec = run_record(run_dir, args.window)
        name = os.path.basename(os.path.normpath(run_dir))
        if rec is None:
            print(f"| `{name}` | unfinished |" + " |" * (len(COLUMNS) - 1))
            continue
        row = [get(rec) for _, get, _ in COLUMNS]
        values.append(row)
        out[name] = dict(zip((h for h, _, _ in COLUMNS), row))
        print(f"| `{name}` | " + " | ".join(format(v, f) for v, (_, _, f) in zip(row, COLUMNS)) + " |")
    if len(values) > 1:
        arr = np.asarray(values, float)
        cells = [f"{format(m, f)} ± {format(s, f)}" for m, s, (_, _, f) in zip(arr.mean(0), arr.std(0), COLUMNS)]
        print(f"| mean ± std ({len(values)}) | " + " | ".join(cells) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"window": args.window, "runs": out}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

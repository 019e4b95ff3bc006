"""Proxy-Q stability of HACO arms: the human-minus-agent gap, the TD loss and test success.

    python experiments/probes/stability.py --arm "clip 10 (default)=results/paper-protocol/main/runs/haco-s*" \
        --arm "Huber 20=results/paper-protocol/stability/runs/huber20-s*" \
        --out results/paper-protocol/stability

Each ``--arm LABEL=GLOB[,GLOB...]`` names a group of HACO run folders (one per seed). From each run's
``metrics.csv`` (one row per training episode) it reads ``proxy_q/human_minus_agent`` (the mean
over the takeover rows of a batch of ``Q(s, a_h) - Q(s, a_n)``, Q units) and ``proxy_q/td_loss``
(the TD term as trained: ``0.5 * e^2``, or the Huber penalty with ``--haco.td_loss huber``, so
compare TD losses only between arms of the same penalty); from ``eval.json`` the 10-scene
periodic test evaluations and from ``summary.json`` the final one on the 50 test scenes.

Writes into ``--out``: ``stability.json`` (per arm and seed: the gap at the ``--at`` steps, each
the mean over the episodes that ended in the 1K steps before; the largest gap and TD loss; the
periodic test success from ``--late`` steps on; the final test success, takeover share and
training violations; per arm mean ± std of the final success and takeover; the intervention-Q
diagnostics below), ``stability.md`` (the same as a table), ``int_q.md`` (the intervention-Q
table) and ``stability.png`` (gap and test success vs env steps, mean ± std band per arm). Prints
both tables.

The intervention-Q diagnostics are the means, over the periodic evaluations from ``--int-from``
steps on (inclusive), of what each evaluation logs in ``eval.json`` (``haco_jax/evaluation/diagnostics.py``):
Q_int's twin min and max at the takeover-start rows of the training episodes of the last 2K
steps, the Monte-Carlo discounted intervention cost that followed those rows, and the same two
over all rows (cost units; None for runs that predate the diagnostics).
"""

from __future__ import annotations

import argparse
import glob
import itertools
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from experiments import figures
from experiments.common.tables import format_cell, load_summary, mean_std
from haco_jax.evaluation.plotting import read_eval, read_metrics

matplotlib.use("Agg")

GAP, TD = "proxy_q/human_minus_agent", "proxy_q/td_loss"
# The intervention-Q diagnostics read from ``eval.json`` and their int_q.md column headers.
INT_COLUMNS = (
    ("q_int_start_min", "Q_int twin min at takeover starts (used)"),
    ("q_int_start_max", "Q_int twin max at takeover starts"),
    ("mc_int_cost_start", "MC discounted future cost at takeover starts"),
    ("q_int_all_min", "Q_int twin min, all rows"),
    ("mc_int_cost_all", "MC cost, all rows"),
)
COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def parse_arm(text: str) -> tuple[str, list]:
    """``"LABEL=GLOB[,GLOB...]"`` -> ``(label, run folders)``: each glob's matches sorted, in the
    order of the globs, each folder once; errors name what is wrong (also a glob matching none)."""
    label, sep, patterns = text.partition("=")
    patterns = [g.strip() for g in patterns.split(",") if g.strip()]
    if not sep or not label.strip() or not patterns:
        raise ValueError(f"--arm {text!r}: expected LABEL=GLOB[,GLOB...]")
    runs = []
    for pattern in patterns:
        matched = sorted(d for d in glob.glob(pattern) if os.path.isdir(d))
        if not matched:
            raise ValueError(f"--arm {text!r}: no run folder matches {pattern!r}")
        runs += [d for d in matched if d not in runs]
    return label.strip(), runs


def value_at(steps: np.ndarray, values: np.ndarray, step: int, window: int = 1000):
    """Mean of the values of the episodes that ended in ``(step - window, step]`` (None when no
    episode did, e.g. a run that stopped before ``step``)."""
    inside = (steps > step - window) & (steps <= step)
    return float(np.nanmean(values[inside])) if inside.any() else None


def int_q_means(history: list, start: int) -> dict:
    """Mean of each ``INT_COLUMNS`` key over the evaluations at ``env_steps >= start`` that logged it."""
    out = {}
    for key, _ in INT_COLUMNS:
        vals = [h[key] for h in history if h["env_steps"] >= start and h.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
    return out


def run_stats(run_dir: str, at: tuple, late: int, int_from: int = 20000) -> dict:
    """One run's stability numbers (see the module docstring)."""
    m = read_metrics(run_dir)
    if not m or GAP not in m:
        raise ValueError(f"{run_dir}: no {GAP} column in metrics.csv (not a HACO run, or no episode yet)")
    steps, gap, td = m["env_steps"], m[GAP], m[TD]
    history = read_eval(run_dir).get("history") or []
    summary = load_summary(run_dir) or {}
    test = summary.get("test") or {}
    steps_done = summary.get("env_steps")
    return {
        "run": run_dir,
        "env_steps": int(steps_done if steps_done is not None else steps[-1]),
        "gap_at": {str(s): value_at(steps, gap, s) for s in at},
        "max_gap": float(np.nanmax(gap)),
        "max_td_loss": float(np.nanmax(td)),
        "late_test_success": [h["success_rate"] for h in history if h["env_steps"] >= late],
        "final_test_success": test.get("success_rate"),
        "final_safe_success": test.get("safe_success_rate"),
        "takeover": (summary["takeover_steps"] / summary["env_steps"]) if summary.get("env_steps") else None,
        "train_violations": summary.get("total_safety_violations"),
        "int_q": int_q_means(history, int_from),
    }


def fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def markdown(arms: dict, at: tuple, late: int) -> str:
    head = [f"gap at {s // 1000}K" for s in at] + [
        "largest gap",
        "largest TD loss",
        f"test success (10 scenes) from {late // 1000}K",
    ]
    head += ["final test success (50)", "mean ± std", "takeover", "training violations"]
    lines = ["| arm | seeds | " + " | ".join(head) + " |", "|" + "---|" * (len(head) + 2)]
    for label, arm in arms.items():
        runs = arm["runs"]
        cells = [" / ".join(fmt(r["gap_at"][str(s)], ".0f") for r in runs) for s in at]
        cells.append(" / ".join(fmt(r["max_gap"], ".0f") for r in runs))
        cells.append(" / ".join(fmt(r["max_td_loss"], ",.0f") for r in runs))
        cells.append(
            " / ".join(
                f"{min(r['late_test_success']):.1f}-{max(r['late_test_success']):.1f}"
                if r["late_test_success"]
                else "-"
                for r in runs
            )
        )
        cells.append(" / ".join(fmt(r["final_test_success"], ".2f") for r in runs))
        cells.append(format_cell(arm["final_test_success"], ".2f"))
        cells.append(format_cell(arm["takeover"], ".1%"))
        cells.append(" / ".join(fmt(r["train_violations"], ".0f") for r in runs))
        lines.append(f"| {label} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def int_q_markdown(arms: dict, int_from: int) -> str:
    """The intervention-Q diagnostics per arm, one value per seed (``seed 0 / seed 1 / ...``)."""
    head = [header for _, header in INT_COLUMNS]
    lines = [
        f"Means over the evaluations from {int_from // 1000}K steps on.",
        "",
        "| arm | seeds | " + " | ".join(head) + " |",
        "|" + "---|" * (len(head) + 2),
    ]
    for label, arm in arms.items():
        runs = arm["runs"]
        cells = [" / ".join(fmt(r["int_q"][key], ".2f") for r in runs) for key, _ in INT_COLUMNS]
        lines.append(f"| {label} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(arms: dict, out: str) -> str:
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for (label, arm), color in zip(arms.items(), itertools.cycle(COLORS)):
        dirs = [r["run"] for r in arm["runs"]]
        gaps = [figures.metric_curve(d, GAP, window=5) for d in dirs]
        end = min(x[-1] for x, _ in gaps)  # where every seed still has episodes: no tail of one seed
        figures.plot_band(axes[0], [(x[x <= end], y[x <= end]) for x, y in gaps], label, color)
        figures.plot_band(axes[1], [figures.eval_curve(d) for d in dirs], label, color, nonnegative=True)
    axes[0].set_ylabel("human-minus-agent proxy-Q gap (5-episode mean)")
    axes[1].set_ylabel("test success (10 scenes; 50 at the end)")
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return figures.save_figure(fig, "Proxy-Q stability (mean ± std over seeds)", out, "stability.png")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--arm", action="append", required=True, metavar="LABEL=GLOB[,GLOB...]", help="a group of HACO run folders"
    )
    p.add_argument("--at", type=int, nargs="+", default=[10000, 20000, 30000], help="steps to read the gap at")
    p.add_argument("--late", type=int, default=24000, help="periodic evaluations from this step on")
    p.add_argument("--int-from", type=int, default=20000, help="intervention-Q means from this step on")
    p.add_argument("--out", default="results/paper-protocol/stability")
    args = p.parse_args(argv)
    try:
        groups = [parse_arm(a) for a in args.arm]
        if len({label for label, _ in groups}) != len(groups):
            raise ValueError("two --arm flags share a label")
        arms = {}
        for label, dirs in groups:
            runs = [run_stats(d, tuple(args.at), args.late, args.int_from) for d in dirs]
            arms[label] = {
                "runs": runs,
                "final_test_success": mean_std(r["final_test_success"] for r in runs),
                "takeover": mean_std(r["takeover"] for r in runs),
            }
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    table = markdown(arms, tuple(args.at), args.late)
    with open(os.path.join(args.out, "stability.md"), "w") as f:
        f.write(table)
    int_table = int_q_markdown(arms, args.int_from)
    with open(os.path.join(args.out, "int_q.md"), "w") as f:
        f.write(int_table)
    with open(os.path.join(args.out, "stability.json"), "w") as f:
        json.dump(
            {
                "argv": sys.argv[1:] if argv is None else list(argv),
                "at": args.at,
                "late": args.late,
                "int_from": args.int_from,
                "arms": arms,
            },
            f,
            indent=2,
        )
    plot(arms, args.out)
    print(table)
    print(int_table)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Figures from the run folders of main.py (and optionally ablations.py).

    python experiments/figures.py [--main results/main] [--ablations results/ablations] \
        [--out results/figures]

Writes into ``--out``:

* ``test_success.png``: test success rate (no guardian) vs env steps, HACO and SAC-RS (mean ±
  std band over seeds; ablation variants as dashed lines when ``--ablations`` has runs);
* ``train_safety_violations.png``: cumulative training safety violations vs env steps (log y),
  HACO and SAC-RS;
* ``takeover.png`` (Figure 3B analog): per-episode takeover rate and episodic intervention cost
  of HACO vs env steps (10-episode moving average per seed, then mean ± std over seeds).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import common  # noqa: E402
from haco_jax.plotting import read_eval, read_metrics, smooth  # noqa: E402

COLORS = {"HACO": "tab:blue", "SAC-RS": "tab:orange"}
ABLATION_COLORS = {"rare-long": "tab:green", "constant-cost": "tab:purple", "no-int-q": "tab:brown"}


def eval_curve(run_dir: str):
    """(env_steps, success) of a run's periodic evaluations (final one appended)."""
    ev = read_eval(run_dir)
    points = [(h["env_steps"], h["success_rate"]) for h in ev.get("history") or []]
    if ev.get("final"):
        points.append((ev["final"]["env_steps"], ev["final"]["success_rate"]))
    points.sort()
    return np.array([p[0] for p in points], float), np.array([p[1] for p in points], float)


def metric_curve(run_dir: str, column: str, window: int = 1):
    m = read_metrics(run_dir)
    if not m or column not in m:
        return np.array([]), np.array([])
    y = m[column]
    return m["env_steps"], smooth(y, window) if window > 1 else y


def plot_band(ax, curves, label: str, color: str, linestyle: str = "-", positive: bool = False):
    grid, mean, std, count = common.band(curves)
    if not len(grid):
        return False
    lo = mean - std
    if positive:
        lo = np.maximum(lo, np.nanmin(mean[mean > 0]) / 2 if np.any(mean > 0) else 1e-1)
    n = int(count.max())
    ax.plot(grid, mean, linestyle, color=color, label=f"{label} (n={n})")
    if n > 1:
        ax.fill_between(grid, lo, mean + std, color=color, alpha=0.2, linewidth=0)
    return True


def runs_by_method(main_dir: str) -> dict:
    return {"HACO": common.seed_dirs(main_dir, "haco"), "SAC-RS": common.seed_dirs(main_dir, "sac")}


def fig_test_success(main_dir: str, ablation_dir, out: str) -> str:
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for method, dirs in runs_by_method(main_dir).items():
        plot_band(ax, [eval_curve(d) for d in dirs], method, COLORS[method])
    if ablation_dir:
        for variant, color in ABLATION_COLORS.items():
            plot_band(ax, [eval_curve(d) for d in common.seed_dirs(ablation_dir, variant)],
                      f"HACO ablation: {variant}", color, "--")
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("test success rate (no guardian)")
    ax.set_title("Test success vs training steps (mean ± std over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    path = os.path.join(out, "test_success.png")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig_violations(main_dir: str, out: str) -> str:
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    drew = False
    for method, dirs in runs_by_method(main_dir).items():
        curves = [metric_curve(d, "total_safety_violations") for d in dirs]
        drew |= plot_band(ax, curves, method, COLORS[method], positive=True)
    if drew:
        ax.set_yscale("log", nonpositive="mask")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("total training safety violations (log scale)")
    ax.set_title("Cumulative training safety violations")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    path = os.path.join(out, "train_safety_violations.png")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig_takeover(main_dir: str, out: str, window: int = 10) -> str:
    dirs = common.seed_dirs(main_dir, "haco")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    plot_band(axes[0], [metric_curve(d, "takeover_rate", window) for d in dirs], "HACO", COLORS["HACO"])
    axes[0].set_ylim(-0.03, 1.03)
    axes[0].set_ylabel("takeover rate per episode")
    axes[0].set_title(f"Takeover rate ({window}-episode moving average)")
    plot_band(axes[1], [metric_curve(d, "intervention_cost", window) for d in dirs], "HACO", COLORS["HACO"])
    axes[1].set_ylabel("episodic intervention cost")
    axes[1].set_title(f"Episodic intervention cost ({window}-episode moving average)")
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle("Human takeover during HACO training (mean ± std over seeds)")
    path = os.path.join(out, "takeover.png")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--main", default="results/main", help="main.py --out folder")
    p.add_argument("--ablations", default=None, help="ablations.py --out folder (optional)")
    p.add_argument("--out", default="results/figures")
    p.add_argument("--window", type=int, default=10, help="episodes in the takeover moving average")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    for path in (fig_test_success(args.main, args.ablations, args.out), fig_violations(args.main, args.out),
                 fig_takeover(args.main, args.out, args.window)):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

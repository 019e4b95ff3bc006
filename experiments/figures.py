"""Figures from the run folders of main.py (and optionally ablations.py).

    python experiments/figures.py [--main results/main] [--ablations results/ablations] \
        [--variant DIR:PREFIX:LABEL ...] [--out results/figures]

Writes into ``--out``:

* ``test_success.png``: test success rate (no guardian) vs env steps, HACO and SAC-RS (mean ±
  std band over seeds; ablation variants as dashed lines when ``--ablations`` has runs); left
  panel: HACO's budget (``--budget`` steps), right panel: the whole SAC-RS run;
* ``train_safety_violations.png``: cumulative training safety violations vs env steps
  (symmetric-log y, so that zero stays on the axis), HACO and SAC-RS, same two panels;
* ``--variant DIR:PREFIX:LABEL`` (repeatable): the runs ``DIR/runs/PREFIX-s<k>`` of a HACO
  variant, drawn beside HACO in ``test_success.png`` and ``takeover.png``;
* ``takeover.png`` (Figure 3B analog): per-episode takeover rate and episodic intervention cost
  of HACO (and each variant) vs env steps (10-episode moving average per seed, then mean ± std over seeds);
* ``table1_curves.png`` (when any Table 1 baseline has runs): test success (top) and cumulative
  training safety violations (bottom) vs env steps on a log axis, one column per family of
  :data:`TABLE1_FAMILIES` (human-in-the-loop, RL and safe RL, IL), HACO in each. CQL trains
  offline (no env steps) and has no curve.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path
from typing import Optional, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root

import matplotlib
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from experiments.common.tables import load_summary
from haco_jax.evaluation.plotting import read_eval, read_metrics, smooth

matplotlib.use("Agg")

COLORS = {"HACO": "tab:blue", "SAC-RS": "tab:orange"}
#: (family title, ((label, run-name prefix, colour), ...)) of the Table 1 figure's columns.
TABLE1_FAMILIES = (
    (
        "Human-in-the-loop (same simulated human)",
        (("PVP", "pvp", "tab:gray"), ("HG-DAgger", "hg-dagger", "tab:red"), ("IWR", "iwr", "tab:green")),
    ),
    (
        "RL and safe RL (env reward and cost)",
        (
            ("SAC-RS", "sac", "tab:orange"),
            ("PPO-RS", "ppo-rs", "tab:purple"),
            ("SAC-Lag", "sac-lag", "tab:brown"),
            ("PPO-Lag", "ppo-lag", "tab:pink"),
            ("CPO", "cpo", "tab:olive"),
        ),
    ),
    ("Imitation (36K expert transitions)", (("GAIL", "gail", "tab:cyan"),)),
)
ABLATION_COLORS = {"rare-long": "tab:green", "constant-cost": "tab:purple", "no-int-q": "tab:brown"}
#: Colours of the ``--variant`` runs, in the order given.
VARIANT_COLORS = ("tab:red", "tab:olive", "tab:cyan", "tab:pink")


def parse_variant(spec: str) -> tuple:
    """``"DIR:PREFIX:LABEL"`` -> ``(DIR, PREFIX, LABEL)``; ``ValueError`` naming the form otherwise."""
    parts = spec.split(":", 2)
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"--variant {spec!r}: expected DIR:PREFIX:LABEL, e.g. results/x:haco-lse:'HACO, log-sum-exp'")
    return tuple(parts)


def band(curves: Sequence[tuple], grid: Optional[np.ndarray] = None, points: int = 200):
    """Mean and std over seeds of curves ``[(x, y), ...]`` interpolated onto a common grid
    (each curve only inside its own x range). Returns ``(grid, mean, std, count)``."""
    curves = [(np.asarray(x, float), np.asarray(y, float)) for x, y in curves if len(x)]
    if not curves:
        return np.array([]), np.array([]), np.array([]), np.array([])
    if grid is None:
        lo = min(x.min() for x, _ in curves)
        hi = max(x.max() for x, _ in curves)
        grid = np.linspace(lo, hi, points)
    stack = np.full((len(curves), len(grid)), np.nan)
    for i, (x, y) in enumerate(curves):
        order = np.argsort(x, kind="stable")
        x, y = x[order], y[order]
        inside = (grid >= x[0]) & (grid <= x[-1])
        stack[i, inside] = np.interp(grid[inside], x, y)
    count = np.sum(~np.isnan(stack), axis=0)
    with warnings.catch_warnings():  # all-nan columns (no seed reaches that step)
        warnings.simplefilter("ignore", category=RuntimeWarning)
        mean = np.nanmean(stack, axis=0)
        std = np.nanstd(stack, axis=0)
    return grid, mean, std, count


def seed_dirs(root: str, prefix: str) -> list:
    """Run folders ``<root>/runs/<prefix>-s<k>`` that exist, sorted by seed."""
    runs = os.path.join(root, "runs")
    if not os.path.isdir(runs):
        return []
    out = []
    for name in os.listdir(runs):
        if (
            name.startswith(prefix + "-s")
            and name[len(prefix) + 2 :].isdigit()
            and os.path.isdir(os.path.join(runs, name))
        ):
            out.append((int(name[len(prefix) + 2 :]), os.path.join(runs, name)))
    return [d for _, d in sorted(out)]


def eval_curve(run_dir: str):
    """(env_steps, success) of a run's periodic evaluations, the final one (all test scenes)
    replacing a periodic one at the same step."""
    ev = read_eval(run_dir)
    final = ev.get("final")
    points = [
        (h["env_steps"], h["success_rate"])
        for h in ev.get("history") or []
        if not final or h["env_steps"] != final["env_steps"]
    ]
    if final:
        points.append((final["env_steps"], final["success_rate"]))
    points.sort()
    return np.array([p[0] for p in points], float), np.array([p[1] for p in points], float)


def metric_curve(run_dir: str, column: str, window: int = 1, hold_to_end: bool = False):
    """(env_steps, value) per training episode from ``metrics.csv``; ``hold_to_end`` extends a
    cumulative column flat to the run's last env step (``summary.json``), so that seeds whose
    last episode ended earlier still count at the end of the band."""
    m = read_metrics(run_dir)
    if not m or column not in m:
        return np.array([]), np.array([])
    x, y = m["env_steps"], smooth(m[column], window) if window > 1 else m[column]
    summary = load_summary(run_dir) if hold_to_end else None
    if summary and summary.get("env_steps", 0) > x[-1]:
        x, y = np.append(x, summary["env_steps"]), np.append(y, y[-1])
    return x, y


def plot_band(ax, curves, label: str, color: str, linestyle: str = "-", nonnegative: bool = False):
    """Mean line and ± std band over seeds; ``nonnegative`` clips the band's lower edge at 0."""
    grid, mean, std, count = band(curves)
    if not len(grid):
        return False
    lo = np.maximum(mean - std, 0.0) if nonnegative else mean - std
    n = int(count.max())
    ax.plot(grid, mean, linestyle, color=color, label=f"{label} (n={n})")
    if n > 1:
        ax.fill_between(grid, lo, mean + std, color=color, alpha=0.2, linewidth=0)
    return True


def runs_by_method(main_dir: str) -> dict:
    return {"HACO": seed_dirs(main_dir, "haco"), "SAC-RS": seed_dirs(main_dir, "sac")}


def save_figure(fig, title: str, out: str, name: str, dpi: int = 120) -> str:
    """Give ``fig`` its title, write it to ``out/name`` and close it; returns the path."""
    fig.suptitle(title)
    path = os.path.join(out, name)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def two_panels(title: str):
    """A figure with a zoom on HACO's budget (left) and the full range (right)."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    fig.suptitle(title)
    return fig, axes


def finish_panels(fig, axes, budget: int, ylabel: str, path: str) -> str:
    axes[0].set_xlim(0, budget * 1.02)
    axes[0].set_title(f"first {budget:,} steps (HACO's budget)")
    axes[1].set_title("whole runs")
    axes[1].axvline(budget, color="gray", linestyle=":", linewidth=1)
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def variant_groups(variants: Sequence[tuple]) -> list:
    """``[(label, seed run folders, colour), ...]`` of the ``--variant`` runs ``(root, prefix,
    label)``, each coloured from :data:`VARIANT_COLORS` in order."""
    return [(label, seed_dirs(root, prefix), c) for (root, prefix, label), c in zip(variants, VARIANT_COLORS)]


def fig_test_success(main_dir: str, ablation_dir, out: str, budget: int, variants: Sequence[tuple] = ()) -> str:
    bands = [
        ([eval_curve(d) for d in dirs], method, COLORS[method], "-")
        for method, dirs in runs_by_method(main_dir).items()
    ]
    bands += [([eval_curve(d) for d in dirs], label, color, "-") for label, dirs, color in variant_groups(variants)]
    if ablation_dir:
        bands += [
            ([eval_curve(d) for d in seed_dirs(ablation_dir, variant)], f"HACO ablation: {variant}", color, "--")
            for variant, color in ABLATION_COLORS.items()
        ]
    fig, axes = two_panels("Test success rate vs training steps (mean ± std over seeds)")
    for ax in axes:
        for curves, label, color, linestyle in bands:
            plot_band(ax, curves, label, color, linestyle)
        ax.set_ylim(-0.03, 1.03)
    return finish_panels(fig, axes, budget, "test success rate (no guardian)", os.path.join(out, "test_success.png"))


def fig_violations(main_dir: str, out: str, budget: int) -> str:
    bands = {
        method: [metric_curve(d, "total_safety_violations", hold_to_end=True) for d in dirs]
        for method, dirs in runs_by_method(main_dir).items()
    }
    fig, axes = two_panels("Cumulative training safety violations (mean ± std over seeds)")
    for ax in axes:
        for method, curves in bands.items():
            plot_band(ax, curves, method, COLORS[method], nonnegative=True)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0)
    return finish_panels(
        fig, axes, budget, "total training safety violations (symlog)", os.path.join(out, "train_safety_violations.png")
    )


def fig_takeover(main_dir: str, out: str, window: int = 10, variants: Sequence[tuple] = ()) -> str:
    groups = [("HACO", seed_dirs(main_dir, "haco"), COLORS["HACO"])]
    groups += variant_groups(variants)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for label, dirs, color in groups:
        plot_band(axes[0], [metric_curve(d, "takeover_rate", window) for d in dirs], label, color)
        plot_band(axes[1], [metric_curve(d, "intervention_cost", window) for d in dirs], label, color)
    axes[0].set_ylim(-0.03, 1.03)
    axes[0].set_ylabel("takeover rate per episode")
    axes[0].set_title(f"Takeover rate ({window}-episode moving average)")
    axes[1].set_ylabel("episodic intervention cost")
    axes[1].set_title(f"Episodic intervention cost ({window}-episode moving average)")
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return save_figure(fig, "Human takeover during HACO training (mean ± std over seeds)", out, "takeover.png")


def fig_table1(main_dir: str, out: str):
    """``table1_curves.png``: test success and cumulative training violations of every Table 1
    method with runs under ``main_dir``, by family, HACO in each column; ``None`` (no file) when
    no baseline of :data:`TABLE1_FAMILIES` has a run."""
    families = [
        (
            title,
            [(label, dirs, color) for label, prefix, color in methods if (dirs := seed_dirs(main_dir, prefix))],
        )
        for title, methods in TABLE1_FAMILIES
    ]
    if not any(methods for _, methods in families):
        return None
    haco = ("HACO", seed_dirs(main_dir, "haco"), COLORS["HACO"])
    fig, axes = plt.subplots(2, len(families), figsize=(6 * len(families), 8.5), squeeze=False)
    for col, (title, methods) in enumerate(families):
        top, bottom = axes[0, col], axes[1, col]
        for label, dirs, color in ([haco] if haco[1] else []) + methods:
            plot_band(top, [eval_curve(d) for d in dirs], label, color)
            curves = [metric_curve(d, "total_safety_violations", hold_to_end=True) for d in dirs]
            plot_band(bottom, curves, label, color, nonnegative=True)
        top.set_title(title)
        top.set_ylim(-0.03, 1.03)
        top.set_ylabel("test success rate (periodic evals; final: all test scenes)")
        bottom.set_yscale("symlog", linthresh=1.0)
        bottom.set_ylim(bottom=0)
        bottom.set_ylabel("total training safety violations (symlog)")
        for ax in (top, bottom):
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel("environment steps (log)")
            ax.grid(alpha=0.3, which="both")
            ax.legend(loc="best", fontsize=8)
    title = "Table 1 methods: test success and training safety violations (mean ± std over seeds)"
    return save_figure(fig, title, out, "table1_curves.png", dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--main", default="results/main", help="main.py --out folder")
    p.add_argument("--ablations", default=None, help="ablations.py --out folder (optional)")
    p.add_argument("--out", default="results/figures")
    p.add_argument("--window", type=int, default=10, help="episodes in the takeover moving average")
    p.add_argument("--budget", type=int, default=30_000, help="HACO's env-step budget (zoom panel)")
    p.add_argument("--variant", action="append", default=[], metavar="DIR:PREFIX:LABEL",
                   help="a HACO variant's runs DIR/runs/PREFIX-s<k>, drawn beside HACO (repeatable)")  # fmt: skip
    args = p.parse_args(argv)
    try:
        variants = [parse_variant(v) for v in args.variant]
    except ValueError as e:
        p.error(str(e))
    if len(variants) > len(VARIANT_COLORS):
        p.error(f"at most {len(VARIANT_COLORS)} --variant")
    os.makedirs(args.out, exist_ok=True)
    for path in (
        fig_test_success(args.main, args.ablations, args.out, args.budget, variants),
        fig_violations(args.main, args.out, args.budget),
        fig_takeover(args.main, args.out, args.window, variants),
        fig_table1(args.main, args.out),
    ):
        if path:
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

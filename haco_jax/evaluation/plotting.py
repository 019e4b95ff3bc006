"""PNG learning curves of a run: test success, takeover rate, intervention cost, safety violations."""

from __future__ import annotations

import csv
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read_metrics(run_dir: str) -> dict[str, np.ndarray]:
    """``metrics.csv`` as columns of floats (empty cells -> nan)."""
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        if os.path.exists(os.path.join(run_dir, "config.json")):
            return {}  # a run that has not finished an episode yet
        raise FileNotFoundError(f"{path} not found: is {run_dir} a run folder?")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    columns = rows[0].keys() if rows else []
    return {c: np.array([float(r[c]) if r[c] != "" else np.nan for r in rows]) for c in columns} if rows else {}


def read_eval(run_dir: str) -> dict:
    path = os.path.join(run_dir, "eval.json")
    if not os.path.exists(path):
        return {"history": [], "final": None}
    with open(path) as f:
        return json.load(f)


def smooth(values: np.ndarray, window: int = 10) -> np.ndarray:
    """Trailing moving average (same length)."""
    if len(values) == 0:
        return values
    window = max(1, min(window, len(values)))
    cumsum = np.cumsum(np.insert(values, 0, 0.0))
    out = np.empty(len(values))
    for i in range(len(values)):
        lo = max(0, i + 1 - window)
        out[i] = (cumsum[i + 1] - cumsum[lo]) / (i + 1 - lo)
    return out


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)


def plot_run(run_dir: str, out: str | None = None) -> str:
    """Write ``curves.png`` (2x2 panels) into ``run_dir``; returns its path."""
    m = read_metrics(run_dir)
    ev = read_eval(run_dir)
    steps = m.get("env_steps", np.array([]))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    name = os.path.basename(os.path.normpath(run_dir))
    fig.suptitle(f"HACO run: {name}")

    ax = axes[0, 0]
    hist = ev.get("history") or []
    if hist:
        ax.plot([h["env_steps"] for h in hist], [h["success_rate"] for h in hist], "o-", label="test success")
        if all("safe_success_rate" in h for h in hist):  # (older runs have no safe success)
            ax.plot(
                [h["env_steps"] for h in hist],
                [h["safe_success_rate"] for h in hist],
                "^:",
                label="safe success (no cost)",
            )
        ax.plot(
            [h["env_steps"] for h in hist],
            [h["route_completion"] for h in hist],
            "s--",
            alpha=0.7,
            label="route completion",
        )
    if ev.get("final"):
        f = ev["final"]
        ax.plot([f["env_steps"]], [f["success_rate"]], "r*", ms=14, label=f"final ({f['episodes']} scenes)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("Test success (no guardian)")
    ax.set_xlabel("env steps")
    _legend(ax)

    ax = axes[0, 1]
    if len(steps):
        ax.plot(steps, m["takeover_rate"], ".", alpha=0.3, label="per episode")
        ax.plot(steps, smooth(m["takeover_rate"]), "-", label="per episode (10-ep mean)")
        ax.plot(steps, m["total_takeover_rate"], "k--", label="cumulative")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("Takeover rate")
    ax.set_xlabel("env steps")
    _legend(ax)

    ax = axes[1, 0]
    if len(steps):
        ax.plot(steps, m["intervention_cost"], ".", alpha=0.3, label="per episode")
        ax.plot(steps, smooth(m["intervention_cost"]), "-", label="10-ep mean")
    ax.set_title("Episodic intervention cost")
    ax.set_xlabel("env steps")
    _legend(ax)

    ax = axes[1, 1]
    if len(steps):
        ax.plot(steps, m["total_safety_violations"], "-", color="tab:red")
    ax.set_title("Total training safety violations")
    ax.set_xlabel("env steps")

    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.tight_layout()
    out = out or os.path.join(run_dir, "curves.png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

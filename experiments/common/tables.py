"""Run summaries to tables: the columns, reading ``summary.json`` (and the SAC-RS report view),
mean ± std over seeds, markdown / JSON writing. Standard deviations are population std
(``ddof=0``); the report of a probe script."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
from typing import Iterable, Optional, Sequence

import numpy as np

# (key, header, dotted path into summary.json, format)
TABLE1_COLUMNS = (
    ("train_violations", "Total training safety violations", "total_safety_violations", ".2f"),
    ("env_steps", "Training data usage (env steps)", "env_steps", ",.0f"),
    ("takeover_steps", "Human takeover steps", "takeover_steps", ",.0f"),
    ("test_return", "Test return", "test.mean_return", ".2f"),
    ("test_cost", "Test safety violation", "test.mean_cost", ".2f"),
    ("test_success", "Test success rate", "test.success_rate", ".2f"),
    ("test_safe_success", "Test safe success rate", "test.safe_success_rate", ".2f"),
    ("test_pinned", "Test pinned episodes (stopped against an object >= 5 s)", "test.pinned_rate", ".2f"),
    ("wall_min", "Wall-clock per run (min)", "wall_min", ".1f"),
)
TABLE2_COLUMNS = tuple(
    c
    for c in TABLE1_COLUMNS
    if c[0] in ("test_return", "test_cost", "test_success", "test_safe_success", "test_pinned")
)


def read_json(path: str) -> Optional[dict]:
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def load_summary(run_dir: str) -> Optional[dict]:
    """``summary.json`` of a finished (not interrupted) run, else None; with ``wall_min``, its
    ``wall_s`` in minutes (the whole run's: a report view at an earlier step has none)."""
    s = read_json(os.path.join(run_dir, "summary.json"))
    if s is None or s.get("interrupted"):
        return None
    return {**s, "wall_min": s["wall_s"] / 60.0} if isinstance(s.get("wall_s"), (int, float)) else s


def table_seeds(seeds: Sequence[int], *runs_dirs: str) -> list:
    """The seeds a table reads: ``seeds`` (the invocation's) and every seed ``k`` of a run folder
    ``<name>-s<k>`` in ``runs_dirs``, sorted. A table so counts every run on disk, also those an
    earlier invocation ran with other ``--seeds`` / ``--seed-start``; the Seeds column says how
    many finished runs each row holds."""
    found = set(seeds)
    for runs_dir in runs_dirs:
        if os.path.isdir(runs_dir):
            for name in os.listdir(runs_dir):
                m = re.fullmatch(r".+-s(\d+)", name)
                if m and os.path.isdir(os.path.join(runs_dir, name)):
                    found.add(int(m.group(1)))
    return sorted(found)


def get_path(d: Optional[dict], dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def sac_report_view(summary: dict, step: Optional[int]) -> Optional[dict]:
    """A SAC-RS summary seen at report step ``step`` (None: the end of training)."""
    if step is None:
        return summary
    rep = (summary.get("reports") or {}).get(str(step))
    if rep is None:
        return None
    return {**rep, "takeover_steps": 0, "env_steps": rep["env_steps"]}


def mean_std(values: Iterable) -> dict:
    """``{"mean", "std", "n", "values"}`` over the non-None values (population std)."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {"mean": None, "std": None, "n": 0, "values": []}
    arr = np.asarray(vals)
    return {"mean": float(arr.mean()), "std": float(arr.std()), "n": len(vals), "values": vals}


def aggregate(summaries: Sequence[dict], columns=TABLE1_COLUMNS) -> dict:
    """Per column mean ± std over a list of summaries."""
    return {key: mean_std(get_path(s, path) for s in summaries) for key, _, path, _ in columns}


def format_cell(stat, fmt: str) -> str:
    """``mean ± std`` (``-`` when missing). ``stat`` is a mean_std dict or a (mean, std) pair."""
    if stat is None:
        return "-"
    if isinstance(stat, dict):
        mean, std, n = stat["mean"], stat["std"], stat["n"]
    else:
        (mean, std), n = stat, 0
    if mean is None:
        return "-"
    text = format(mean, fmt)
    if std is not None and (n != 1):
        text += f" ± {format(std, fmt)}"
    return text


@dataclasses.dataclass
class Row:
    method: str
    source: str  # "ours" or "paper"
    stats: dict  # key -> mean_std dict (ours) or (mean, std) / None (paper)
    n: int = 0
    note: str = ""


def markdown_table(rows: Sequence[Row], columns=TABLE1_COLUMNS, title: str = "") -> str:
    headers = ["Method", "Source", "Seeds"] + [c[1] for c in columns]
    lines = [f"## {title}", ""] if title else []
    lines += ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for r in rows:
        cells = [r.method + (f" ({r.note})" if r.note else ""), r.source, str(r.n) if r.source == "ours" else "-"]
        cells += [format_cell(r.stats.get(key), fmt) for key, _, _, fmt in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table(out_dir: str, rows: Sequence[Row], columns, title: str, footer: str = "") -> str:
    """Write ``table.md`` and ``table.json`` into ``out_dir``; returns the markdown."""
    os.makedirs(out_dir, exist_ok=True)
    md = markdown_table(rows, columns, title)
    if footer:
        md += "\n" + footer.rstrip() + "\n"
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write(md)
    payload = {
        "title": title,
        "columns": [{"key": k, "header": h, "summary_path": p} for k, h, p, _ in columns],
        "rows": [
            {
                "method": r.method,
                "source": r.source,
                "n": r.n,
                "note": r.note,
                "stats": {
                    k: (v if isinstance(v, dict) or v is None else {"mean": v[0], "std": v[1]})
                    for k, v in r.stats.items()
                },
            }
            for r in rows
        ],
    }
    with open(os.path.join(out_dir, "table.json"), "w") as f:
        json.dump(payload, f, indent=2)
    return md


def paper_row(method: str, table: dict, label: Optional[str] = None) -> Row:
    return Row(label or method, "paper", dict(table[method]))


def write_probe_report(path: str, header: Sequence[str], cell_rows: Sequence[Sequence[str]], config: dict,
                       results: list) -> None:  # fmt: skip
    """A probe script's output: print ``header`` / ``cell_rows`` as a markdown table and write
    ``{"config", "command", "results"}`` (the command line from ``sys.argv``) to ``path`` (JSON)."""
    print("\n| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for cells in cell_rows:
        print("| " + " | ".join(cells) + " |")
    with open(path, "w") as f:
        json.dump({"config": config, "command": " ".join(sys.argv), "results": results}, f, indent=1)
    print(f"wrote {path}")

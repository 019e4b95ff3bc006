"""Table 1's rows (:mod:`experiments.main`): which runs of ``<out>/runs`` make each row, their
labels beside the paper's numbers, and the table's footer."""

from __future__ import annotations

import os

from experiments.common.jobs import haco_run_dir
from experiments.common.paper import PAPER_TABLE1
from experiments.common.paths import section
from experiments.common.tables import Row, aggregate, load_summary, paper_row, read_json, sac_report_view

# The RL and safe-RL baselines without a human (issue 13): method -> (Table 1 label, the
# argparse attribute of its env-step budget, env steps between periodic evaluations).
NO_HUMAN = {
    "ppo-rs": ("PPO-RS", "ppo_steps", 20_000),
    "sac-lag": ("SAC-Lag", "sac_steps", 5_000),
    "ppo-lag": ("PPO-Lag", "ppo_steps", 20_000),
    "cpo": ("CPO", "ppo_steps", 20_000),
}
# The methods trained on the expert demonstrations in the one trainer (they wait for the demos):
# method -> (Table 1 label, the argparse attribute of its budget, steps between periodic evaluations).
# GAIL interacts (env steps, reported at --steps as SAC-RS); CQL and BC are offline (gradient steps).
ON_DEMOS = {
    "gail": ("GAIL", "gail_steps", 5_000),
    "cql": ("CQL", "cql_steps", 10_000),
    "bc": ("BC", "bc_steps", 20_000),
}


def summaries(out: str, prefix: str, seeds) -> list:
    """The finished runs' summaries."""
    found = [load_summary(haco_run_dir(out, prefix, s)) for s in seeds]
    return [s for s in found if s is not None]


def report_views(out: str, prefix: str, seeds, step: int) -> list:
    """Every run's report at env step ``step`` (a 50-scene evaluation with the training counters
    at that step), also of runs interrupted after it: a report does not change when the run goes on."""
    found = [read_json(os.path.join(haco_run_dir(out, prefix, s), "summary.json")) for s in seeds]
    views = [sac_report_view(s, step) for s in found if s is not None]
    return [v for v in views if v is not None]


def il_summaries(out: str, method: str, seeds) -> list:
    """HG-DAgger / IWR summaries whose ``env_steps`` (the table's training data) count the
    warm-up demo rows too (``config.json``: ``warmup_rows`` when ``warmup_demos`` is set)."""
    found = []
    for seed in seeds:
        run_dir = haco_run_dir(out, method, seed)
        summary = load_summary(run_dir)
        if summary is not None:
            sec = (read_json(os.path.join(run_dir, "config.json")) or {}).get(section(method)) or {}
            warmup = int(sec.get("warmup_rows", 0)) if sec.get("warmup_demos") else 0
            found.append({**summary, "env_steps": summary.get("env_steps", 0) + warmup})
    return found


def build_rows(out: str, steps: int, seeds) -> list:
    """Table 1's rows (ours beside the paper's) from the runs under ``<out>/runs``; ``steps``:
    HACO's budget, where the longer-trained baselines are reported too."""
    rows = []
    expert = load_summary(os.path.join(out, "runs", "expert"))
    expert = {k: v for k, v in expert.items() if k != "wall_min"} if expert else None  # not trained
    rows.append(
        Row(
            "Expert",
            "ours",
            aggregate([expert] if expert else []),
            int(bool(expert)),
            "rule-based, simulated human",
        )
    )
    rows.append(paper_row("Expert", PAPER_TABLE1, "Human expert"))
    sac = summaries(out, "sac", seeds)
    at = report_views(out, "sac", seeds, steps)
    rows.append(Row("SAC-RS", "ours", aggregate(at), len(at), f"at {steps:,} steps"))
    rows.append(Row("SAC-RS", "ours", aggregate(sac), len(sac), "end of training"))
    rows.append(paper_row("SAC-RS", PAPER_TABLE1))
    for method, (label, _, _) in NO_HUMAN.items():
        found, at = summaries(out, method, seeds), report_views(out, method, seeds, steps)
        if found or at:
            rows.append(Row(label, "ours", aggregate(at), len(at), f"at {steps:,} steps"))
            rows.append(Row(label, "ours", aggregate(found), len(found), "end of training"))
            rows.append(paper_row(label, PAPER_TABLE1))
    # an offline run's training data is its demonstration rows (it takes no env step)
    cql = [{**s, "env_steps": (s.get("offline") or {}).get("demo_rows", 0)} for s in summaries(out, "cql", seeds)]
    if cql:
        rows.append(Row("CQL", "ours", aggregate(cql), len(cql), "offline"))
        rows.append(paper_row("CQL", PAPER_TABLE1))
    # BC's training data: its demonstration rows, every one an expert (takeover) action (the
    # summaries of BC's former own command hold them already: no "offline" entry)
    bc = [
        {**s, "env_steps": s["offline"]["demo_rows"], "takeover_steps": s["offline"]["demo_rows"]}
        if "offline" in s
        else s
        for s in summaries(out, "bc", seeds)
    ]
    rows.append(Row("BC", "ours", aggregate(bc), len(bc), "offline"))
    rows.append(paper_row("BC", PAPER_TABLE1))
    gail, at = summaries(out, "gail", seeds), report_views(out, "gail", seeds, steps)
    if gail or at:
        rows.append(Row("GAIL", "ours", aggregate(at), len(at), f"at {steps:,} steps"))
        rows.append(Row("GAIL", "ours", aggregate(gail), len(gail), "end of training"))
        rows.append(paper_row("GAIL", PAPER_TABLE1))
    for method, label in (("hg-dagger", "HG-DAgger"), ("iwr", "IWR")):
        found = il_summaries(out, method, seeds)
        if found:
            rows.append(Row(label, "ours", aggregate(found), len(found)))
            rows.append(paper_row(label, PAPER_TABLE1))
    haco = summaries(out, "haco", seeds)
    rows.append(Row("HACO", "ours", aggregate(haco), len(haco)))
    rows.append(paper_row("HACO", PAPER_TABLE1))
    pvp = summaries(out, "pvp", seeds)
    if pvp:
        rows.append(Row("PVP", "ours", aggregate(pvp), len(pvp), "Peng et al. 2023; not in the paper's Table 1"))
    return rows


FOOTER = """\
Training data usage: env steps of the run (BC, CQL: demonstration transitions; HG-DAgger, IWR:
their warm-up demonstrations plus env steps). Human takeover steps: env steps in which the
(simulated) human overrode the agent. Test columns: the deterministic policy alone on the 50
test scenes (return, episode safety cost, success = arrival, safe success = arrival with zero
episode cost). A collision costs 1 per contact event
and does not end the episode (the paper's protocol; `env.crash_terminates false`), so a success
may have collided on the way. Mean ± population std over seeds. Paper SAC-RS was trained for 1M
steps; the paper reports no safe success."""

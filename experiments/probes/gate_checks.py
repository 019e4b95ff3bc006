"""The verdicts of :mod:`experiments.probes.gate_sanity`: its rows (one per judge, style, split and
fixed agent) against the bars of properties P1-P3 and P5-P7 (the agents and what each property
asks are in that module's docstring; P4, the reaction delay, is reported, not judged)."""

from __future__ import annotations

import numpy as np

P1_MAX_TAKEOVER = 0.10  # expert + exploration noise: taken over on at most 10% of the steps
P2_LIMIT_STEPS = 30  # stop / crawl: taken over within 3 s of falling below 30% of the expert's speed
P3_MIN_TAKEOVER = 0.70  # random: taken over on at least 70% of the steps ...
P3_MAX_VIOLATIONS_PER_1000 = 1.0  # ... with at most 1 safety violation per 1,000 guarded steps
P6_MAX_TAKEOVER = 0.05  # lane keeper: taken over on at most 5% of the steps
P7_MIN_LEAD_S = 2.0  # static-blind: median lead of the takeovers before a static object


def checks(rows: list[dict]) -> list[dict]:
    """The P1-P3 / P6 / P7 verdicts per (judge, style, split), then the P5 ones per (judge, split, agent)."""
    out = []
    keys = sorted({(r["judge"], r["style"], r["split"]) for r in rows})
    for judge, style, split in keys:
        by = {r["agent"]: r for r in rows if (r["judge"], r["style"], r["split"]) == (judge, style, split)}
        c = dict(judge=judge, style=style, split=split)
        if "expert-noise" in by:
            c["P1_noise_floor_takeover"] = by["expert-noise"]["takeover_rate"]
            c["P1_ok"] = c["P1_noise_floor_takeover"] <= P1_MAX_TAKEOVER
        for a in ("stop", "crawl"):
            if a in by:
                lat = [e["p2_latency"] for e in by[a]["per_episode"] if e["slow_at"] is not None]
                c[f"P2_{a}_latency_steps"] = lat
                c[f"P2_{a}_ok"] = bool(lat) and all(x is not None and x <= P2_LIMIT_STEPS for x in lat)
        if "random" in by:
            r = by["random"]
            c["P3_random_takeover"] = r["takeover_rate"]
            c["P3_violations_per_1000"] = r["violations_per_1000"]
            c["P3_ok"] = (
                r["takeover_rate"] >= P3_MIN_TAKEOVER and r["violations_per_1000"] <= P3_MAX_VIOLATIONS_PER_1000
            )
        if "lane-keeper" in by:
            c["P6_lane_keeper_takeover"] = by["lane-keeper"]["takeover_rate"]
            c["P6_ok"] = c["P6_lane_keeper_takeover"] <= P6_MAX_TAKEOVER
        if "static-blind" in by:
            leads = by["static-blind"]["static_leads_s"]
            c["P7_static_takeovers"] = len(leads)
            c["P7_median_lead_s"] = float(np.median(leads)) if leads else None
            c["P7_ok"] = bool(leads) and float(np.median(leads)) >= P7_MIN_LEAD_S
        out.append(c)
    for judge in sorted({r["judge"] for r in rows}):
        for split in sorted({r["split"] for r in rows}):
            for agent in ("expert-noise", "random"):
                fs = [
                    r
                    for r in rows
                    if (r["judge"], r["split"], r["agent"], r["style"]) == (judge, split, agent, "frequent-short")
                ]
                rl = [
                    r
                    for r in rows
                    if (r["judge"], r["split"], r["agent"], r["style"]) == (judge, split, agent, "rare-long")
                ]
                if fs and rl:
                    out.append(
                        dict(
                            judge=judge,
                            split=split,
                            agent=agent,
                            P5_starts_per_100=[fs[0]["starts_per_100"], rl[0]["starts_per_100"]],
                            P5_mean_length=[fs[0]["mean_takeover_length"], rl[0]["mean_takeover_length"]],
                            # fewer starts, and longer takeovers where rare-long took over at all
                            P5_ok=(
                                rl[0]["starts_per_100"] < fs[0]["starts_per_100"]
                                and (
                                    rl[0]["starts_per_100"] == 0
                                    or rl[0]["mean_takeover_length"] > fs[0]["mean_takeover_length"]
                                )
                            ),
                        )
                    )
    return out

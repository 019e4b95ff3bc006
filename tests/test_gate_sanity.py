"""The verdicts of experiments/probes/gate_sanity.py (``gate_checks.py``) on hand-made rows (no env needed)."""

from experiments.probes import gate_sanity
from experiments.probes.gate_checks import checks


def row(agent, style="frequent-short", takeover=0.0, starts=0.0, length=0.0, viol=0.0, latencies=()):
    eps = [dict(slow_at=0, p2_latency=x) for x in latencies]
    return dict(
        judge="behaviour",
        style=style,
        split="train",
        agent=agent,
        takeover_rate=takeover,
        starts_per_100=starts,
        mean_takeover_length=length,
        violations_per_1000=viol,
        per_episode=eps,
    )


def verdict(rows, **match):
    return next(c for c in checks(rows) if all(c.get(k) == v for k, v in match.items()))


def test_verdicts_pass_and_fail_on_the_bars():
    good = [row("expert-noise", takeover=0.05), row("stop", latencies=(6, 30)), row("random", takeover=0.8, viol=0.5)]
    c = verdict(good, style="frequent-short")
    assert c["P1_ok"] and c["P2_stop_ok"] and c["P3_ok"]
    bad = [row("expert-noise", takeover=0.11), row("stop", latencies=(6, 31)), row("random", takeover=0.8, viol=1.5)]
    c = verdict(bad, style="frequent-short")
    assert not c["P1_ok"] and not c["P2_stop_ok"] and not c["P3_ok"]
    never = [row("stop", latencies=(None,))]  # slowed down and was never taken over
    assert not verdict(never, style="frequent-short")["P2_stop_ok"]


def test_p5_compares_the_styles():
    rows = [
        row("random", takeover=0.8, starts=4.0, length=17.0),
        row("random", style="rare-long", takeover=0.9, starts=1.0, length=90.0),
    ]
    assert verdict(rows, agent="random")["P5_ok"]
    rows[1]["mean_takeover_length"] = 10.0
    assert not verdict(rows, agent="random")["P5_ok"]


def test_gate_flags_override_every_cases_config_but_not_its_judge_style_or_seed():
    from types import SimpleNamespace

    args = SimpleNamespace(seed=3, **{"gate.deviation_threshold": "1.5"})
    cfg = gate_sanity.case_gate_config("behaviour", "rare-long", args)
    assert (cfg.judge, cfg.style, cfg.seed, cfg.deviation_threshold) == ("behaviour", "rare-long", 3, 1.5)
    assert cfg.resolved().min_takeover_steps == 30  # the other fields keep the style's preset
    assert gate_sanity.case_gate_config("behaviour", "rare-long", SimpleNamespace(seed=3)).deviation_threshold is None


def test_p6_and_p7_verdicts():
    ok = [
        dict(row("lane-keeper", takeover=0.05)),
        dict(row("static-blind"), static_leads_s=[1.5, 2.5, 3.0]),
    ]
    c = verdict(ok, style="frequent-short")
    assert c["P6_ok"] and c["P7_ok"] and c["P7_median_lead_s"] == 2.5 and c["P7_static_takeovers"] == 3
    bad = [dict(row("lane-keeper", takeover=0.06)), dict(row("static-blind"), static_leads_s=[1.0, 1.9, 3.0])]
    c = verdict(bad, style="frequent-short")
    assert not c["P6_ok"] and not c["P7_ok"]
    assert not verdict([dict(row("static-blind"), static_leads_s=[])], style="frequent-short")["P7_ok"]

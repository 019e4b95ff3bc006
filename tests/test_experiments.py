"""experiments/common/ aggregation and job running; main.py / ablations.py / figures.py and the probes, smoke."""

import csv
import json
import os
import sys

import numpy as np
import pytest

from experiments.common.jobs import haco_job, make_job, run_jobs
from experiments.common.log import log_invocation
from experiments.common.paper import PAPER_TABLE1
from experiments.common.tables import (
    TABLE1_COLUMNS,
    Row,
    aggregate,
    format_cell,
    paper_row,
    sac_report_view,
    write_table,
)
from experiments.figures import band


def _fake_summary(violations, steps, takeover, ret, cost, success):
    return {
        "interrupted": False,
        "env_steps": steps,
        "takeover_steps": takeover,
        "total_safety_violations": violations,
        "test": {"mean_return": ret, "mean_cost": cost, "success_rate": success, "route_completion": 1.0},
    }


def test_aggregate_mean_std():
    summaries = [
        _fake_summary(10, 30000, 8000, 300.0, 1.0, 0.8),
        _fake_summary(20, 30000, 9000, 340.0, 0.5, 0.9),
        _fake_summary(30, 30000, 7000, 380.0, 0.0, 1.0),
    ]
    agg = aggregate(summaries)
    assert agg["train_violations"]["mean"] == pytest.approx(20.0)
    assert agg["train_violations"]["std"] == pytest.approx(np.std([10, 20, 30]))
    assert agg["test_return"]["mean"] == pytest.approx(340.0)
    assert agg["test_success"]["std"] == pytest.approx(np.std([0.8, 0.9, 1.0]))
    assert agg["takeover_steps"]["n"] == 3 and agg["env_steps"]["std"] == 0.0
    assert format_cell(agg["test_return"], ".2f") == f"340.00 ± {np.std([300, 340, 380]):.2f}"
    # missing values are skipped; an empty column prints "-"
    agg = aggregate([{**summaries[0], "takeover_steps": None}])
    assert agg["takeover_steps"]["n"] == 0 and format_cell(agg["takeover_steps"], ".0f") == "-"
    assert format_cell(agg["test_return"], ".2f") == "300.00"  # one seed: no ± part


def test_sac_report_view_and_table(tmp_path):
    s = {
        **_fake_summary(2000, 200000, 0, 380.0, 0.5, 0.8),
        "reports": {
            "30000": {
                "env_steps": 30000,
                "total_safety_violations": 900.0,
                "test": {"mean_return": 100.0, "mean_cost": 2.0, "success_rate": 0.1},
            }
        },
    }
    view = sac_report_view(s, 30000)
    assert view["env_steps"] == 30000 and view["total_safety_violations"] == 900.0
    assert sac_report_view(s, 12345) is None and sac_report_view(s, None) is s
    rows = [
        Row("SAC-RS", "ours", aggregate([view]), 1, "at 30,000 steps"),
        paper_row("HACO", PAPER_TABLE1),
    ]
    md = write_table(str(tmp_path), rows, TABLE1_COLUMNS, "T")
    assert "| SAC-RS (at 30,000 steps) | ours | 1 | 900.00 | 30,000 | 0 | 100.00 | 2.00 | 0.10 | - |" in md
    assert "Test success rate | Test safe success rate |" in md  # the safe-success column, after success
    assert "30.14 ± 11.36" in md and "8,316 ± 498" in md and "0.83 ± 0.04" in md
    payload = json.loads((tmp_path / "table.json").read_text())
    assert payload["rows"][1]["stats"]["test_success"] == {"mean": 0.83, "std": 0.04}


def test_band_interpolates_and_ignores_out_of_range():
    grid, mean, std, count = band([([0, 10], [0, 10]), ([0, 5], [2, 2])], grid=np.array([0, 5, 10]))
    np.testing.assert_allclose(mean, [1.0, 3.5, 10.0])
    np.testing.assert_allclose(std, [1.0, 1.5, 0.0])
    np.testing.assert_array_equal(count, [2, 2, 1])


def test_run_jobs_skip_dependencies_and_failures(tmp_path):
    py = sys.executable
    done_a, done_b = tmp_path / "a.done", tmp_path / "b.done"
    skip = tmp_path / "skip.done"
    skip.write_text("")
    jobs = [
        make_job(
            "b",
            [py, "-c", f"import os; assert os.path.exists({str(done_a)!r}); open({str(done_b)!r}, 'w')"],
            str(done_b),
            str(tmp_path / "b.log"),
            after=("a",),
        ),
        make_job("a", [py, "-c", f"open({str(done_a)!r}, 'w')"], str(done_a), str(tmp_path / "a.log")),
        make_job("skip", [py, "-c", "raise SystemExit(1)"], str(skip), str(tmp_path / "s.log")),
        make_job("bad", [py, "-c", "raise SystemExit(3)"], str(tmp_path / "never"), str(tmp_path / "bad.log")),
        make_job("after-bad", [py, "-c", "pass"], str(tmp_path / "never2"), str(tmp_path / "ab.log"), after=("bad",)),
    ]
    from haco_jax.sweep import SequentialExecutor

    executor = SequentialExecutor()  # the fallback without Ray; the Ray executor: tests/test_sweep.py
    try:
        status = run_jobs(jobs, executor, poll_s=0.05, echo=lambda _: None)
    finally:
        executor.close()
    assert status["a"] == "ok" and status["b"] == "ok" and status["skip"] == "skipped"
    assert status["bad"].startswith("failed (rc 3") and status["after-bad"] == "blocked"
    log_invocation(str(tmp_path / "commands.md"), "experiments/x.py", ["--seeds", "2"], jobs, status)
    log = (tmp_path / "commands.md").read_text()
    assert "python experiments/x.py --seeds 2" in log
    assert "- skipped: `" in log and "- blocked: `" in log and "- failed (rc 3" in log and log.count("- ran: `") == 2


def _write_fake_run(run_dir, steps, success, with_takeover=True):
    os.makedirs(run_dir, exist_ok=True)
    cols = ["env_steps", "total_safety_violations", "takeover_rate", "intervention_cost"]
    with open(os.path.join(run_dir, "metrics.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols if with_takeover else cols[:2])
        for i, s in enumerate(steps):
            w.writerow([s, i + 1, 0.5 / (i + 1), 10.0 / (i + 1)][: 4 if with_takeover else 2])
    hist = [{"env_steps": s, "success_rate": v, "route_completion": v} for s, v in zip(steps, success)]
    with open(os.path.join(run_dir, "eval.json"), "w") as f:
        json.dump({"history": hist, "final": None}, f)


def test_figures_from_fake_runs(tmp_path):
    from experiments import figures

    root = tmp_path / "main"
    for seed in range(2):
        _write_fake_run(str(root / "runs" / f"haco-s{seed}"), [100, 200, 300], [0.1, 0.4 + 0.1 * seed, 0.8])
        _write_fake_run(str(root / "runs" / f"sac-s{seed}"), [100, 400, 900], [0.0, 0.1, 0.2], with_takeover=False)
    out = tmp_path / "fig"
    assert figures.main(["--main", str(root), "--out", str(out)]) == 0
    for name in ("test_success.png", "train_safety_violations.png", "takeover.png"):
        assert (out / name).stat().st_size > 10_000, name
    haco_only = tmp_path / "haco-only"
    _write_fake_run(str(haco_only / "runs" / "haco-s0"), [100, 200], [0.1, 0.2])
    assert figures.fig_table1(str(haco_only), str(tmp_path)) is None  # no Table 1 baseline has a run
    _write_fake_run(str(root / "runs" / "iwr-s0"), [100, 500, 2000], [0.0, 0.2, 0.3], with_takeover=False)
    _write_fake_run(str(root / "runs" / "ppo-lag-s0"), [100, 5000, 90000], [0.0, 0.1, 0.6], with_takeover=False)
    assert figures.main(["--main", str(root), "--out", str(out)]) == 0
    assert (out / "table1_curves.png").stat().st_size > 10_000
    variant = tmp_path / "variant"
    _write_fake_run(str(variant / "runs" / "haco-lse-s0"), [100, 200, 300], [0.5, 0.6, 0.9])
    before = (out / "test_success.png").read_bytes()
    assert figures.main(["--main", str(root), "--out", str(out), "--variant", f"{variant}:haco-lse:HACO, LSE"]) == 0
    assert (out / "test_success.png").read_bytes() != before  # the variant's band is drawn
    assert figures.parse_variant("a/b:haco-lse:HACO, x: y") == ("a/b", "haco-lse", "HACO, x: y")
    with pytest.raises(ValueError, match="DIR:PREFIX:LABEL"):
        figures.parse_variant("a/b:haco-lse")


def test_figure_curves_hold_cumulative_counts_and_prefer_the_final_eval(tmp_path):
    from experiments import figures

    run_dir = str(tmp_path / "runs" / "haco-s0")
    _write_fake_run(run_dir, [100, 200, 300], [0.1, 0.4, 0.5])
    with open(os.path.join(run_dir, "summary.json"), "w") as f:
        json.dump(_fake_summary(3, 350, 10, 1.0, 0.0, 0.5), f)
    x, y = figures.metric_curve(run_dir, "total_safety_violations", hold_to_end=True)
    assert x.tolist() == [100, 200, 300, 350] and y.tolist() == [1, 2, 3, 3]  # held to the run's end
    x, _ = figures.metric_curve(run_dir, "total_safety_violations")
    assert x.tolist() == [100, 200, 300]
    with open(os.path.join(run_dir, "eval.json")) as f:
        ev = json.load(f)
    ev["final"] = {"env_steps": 300, "success_rate": 0.9}
    with open(os.path.join(run_dir, "eval.json"), "w") as f:
        json.dump(ev, f)
    x, y = figures.eval_curve(run_dir)
    assert x.tolist() == [100, 200, 300] and y.tolist() == [0.1, 0.4, 0.9]  # final replaces step 300


def _write_fake_haco_run(run_dir, gaps, td, success, final_success):
    """A HACO run folder with one metrics row per 1K steps (``gaps``/``td`` per episode)."""
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "metrics.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "proxy_q/human_minus_agent", "proxy_q/td_loss"])
        for i, (g, t) in enumerate(zip(gaps, td)):
            w.writerow([1000 * (i + 1), g, t])
    hist = [{"env_steps": 2000 * (i + 1), "success_rate": v} for i, v in enumerate(success)]
    with open(os.path.join(run_dir, "eval.json"), "w") as f:
        json.dump({"history": hist, "final": {"env_steps": 1000 * len(gaps), "success_rate": final_success}}, f)
    with open(os.path.join(run_dir, "summary.json"), "w") as f:
        json.dump(_fake_summary(2, 1000 * len(gaps), 300 * len(gaps), 1.0, 0.0, final_success), f)


def test_stability_table_reads_gap_td_and_success_per_arm(tmp_path):
    from experiments.probes import stability

    runs = tmp_path / "runs"
    _write_fake_haco_run(str(runs / "a-s0"), [1, 5, 50, 20], [10, 80, 900, 30], [0.2, 0.6], 0.4)
    _write_fake_haco_run(str(runs / "a-s1"), [2, 4, 6, 8], [10, 20, 30, 40], [0.1, 0.3], 0.8)
    _write_fake_haco_run(str(runs / "b-s0"), [1, 1, 1], [1, 1, 1], [0.5], 0.5)
    out = tmp_path / "out"
    argv = ["--arm", f"A={runs}/a-s*", "--arm", f"B={runs}/b-s*", "--at", "2000", "4000", "--late", "4000"]
    assert stability.main([*argv, "--out", str(out)]) == 0
    arms = json.loads((out / "stability.json").read_text())["arms"]
    a0, a1 = arms["A"]["runs"]
    assert a0["gap_at"] == {"2000": 5.0, "4000": 20.0} and a0["max_gap"] == 50.0 and a0["max_td_loss"] == 900.0
    assert a0["late_test_success"] == [0.6] and a0["takeover"] == pytest.approx(0.3)
    assert arms["A"]["final_test_success"]["mean"] == pytest.approx(0.6)
    assert arms["B"]["runs"][0]["gap_at"]["4000"] is None  # the run ended at 3K
    table = (out / "stability.md").read_text()
    assert "| A | 2 | 5 / 4 | 20 / 8 | 50 / 8 |" in table and "0.60 ± 0.20" in table
    assert (out / "stability.png").stat().st_size > 10_000
    # intervention-Q diagnostics: None where the runs predate them, else means from --int-from on
    assert arms["B"]["runs"][0]["int_q"]["q_int_start_min"] is None
    path = runs / "a-s0" / "eval.json"
    record = json.loads(path.read_text())
    for h, q, mc in zip(record["history"], (-3.0, -1.0), (2.0, 6.0)):
        h.update(q_int_start_min=q, q_int_start_max=q + 0.5, mc_int_cost_start=mc)
    path.write_text(json.dumps(record))
    assert stability.main([*argv, "--int-from", "2000", "--out", str(out)]) == 0
    int_q = json.loads((out / "stability.json").read_text())["arms"]["A"]["runs"][0]["int_q"]
    assert int_q["q_int_start_min"] == pytest.approx(-2.0) and int_q["mc_int_cost_start"] == pytest.approx(4.0)
    assert int_q["q_int_all_min"] is None
    assert stability.main([*argv, "--int-from", "4000", "--out", str(out)]) == 0
    int_table = (out / "int_q.md").read_text()
    assert "from 4K steps on" in int_table and "| A | 2 | -1.00 / - | -0.50 / - | 6.00 / - |" in int_table
    assert stability.main(["--arm", f"A={runs}/none-s*", "--out", str(out)]) == 2  # nothing matches
    assert stability.main(["--arm", "no-equals-sign", "--out", str(out)]) == 2
    # an arm of several globs: their folders in glob order, each once; a glob matching none is an error
    assert stability.parse_arm(f"AB={runs}/b-s*, {runs}/a-s*,{runs}/b-s0") == (
        "AB",
        [str(runs / "b-s0"), str(runs / "a-s0"), str(runs / "a-s1")],
    )
    assert stability.main(["--arm", f"A={runs}/a-s*,{runs}/none-s*", "--out", str(out)]) == 2
    assert stability.main(["--arm", f"A={runs}/a-s*", "--arm", f"A={runs}/b-s*", "--out", str(out)]) == 2


def test_main_expert_only_and_ablation_table(tmp_path):
    from experiments import ablations
    from experiments import main as main_script

    out = tmp_path / "main"
    assert main_script.main(["--only", "expert", "--tiny", "--seeds", "1", "--out", str(out)]) == 0
    md = (out / "table.md").read_text()
    assert "| Expert (rule-based, simulated human) | ours | 1 | - | - | - |" in md
    expert = json.loads((out / "runs" / "expert" / "summary.json").read_text())["test"]
    assert {"safe_success_rate", "collisions_per_episode", "success_rate", "mean_cost"} <= set(expert)
    row = [line for line in md.splitlines() if line.startswith("| Expert (rule-based")][0]
    cells = f"| {expert['success_rate']:.2f} | {expert['safe_success_rate']:.2f} | {expert['pinned_rate']:.2f} | - |"
    assert row.endswith(cells)  # no training
    assert json.loads((out / "table.json").read_text())["rows"]
    log = (out / "commands.md").read_text()
    assert log.startswith("# Commands that produced this folder")
    assert "python experiments/main.py --only expert --tiny --seeds 1" in log and "ran: the expert row" in log
    # a second invocation is appended, not overwritten
    assert main_script.main(["--only", "expert", "--tiny", "--seeds", "1", "--out", str(out), "--table-only"]) == 0
    log = (out / "commands.md").read_text()
    assert log.count("\n## ") == 2 and "ran: the expert row" in log and "table only: no runs started" in log
    # ablations reuse main's finished HACO runs with the same budget as the baseline row
    run_dir = out / "runs" / "haco-s0"
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps({"run": {"total_steps": 200}}))
    fake = _fake_summary(1, 200, 50, 123.0, 0.5, 0.25)
    fake["test"]["safe_success_rate"] = 0.125
    (run_dir / "summary.json").write_text(json.dumps(fake))
    abl = tmp_path / "abl"
    assert (
        ablations.main(
            [
                "--steps",
                "200",
                "--seeds",
                "1",
                "--only",
                "haco",
                "--main-out",
                str(out),
                "--out",
                str(abl),
                "--table-only",
            ]
        )
        == 0
    )
    md = (abl / "table.md").read_text()
    assert "| HACO | ours | 1 | 123.00 | 0.50 | 0.25 | 0.12 |" in md
    assert "| (a) Human intervenes less frequently | paper | - | 220.03 | 0.87 | 0.40 | - |" in md
    assert "table only" in (abl / "commands.md").read_text()
    assert (
        ablations.build_jobs(
            ablations.parse_args(
                ["--steps", "200", "--seeds", "1", "--only", "haco", "--main-out", str(out), "--out", str(abl)]
            ),
            [0],
        )
        == []
    )
    # with --extra flags main's default-config runs are not the baseline: HACO runs with the flags
    extra = ["--extra", "--haco.conservative_action logsumexp"]
    jobs = ablations.build_jobs(
        ablations.parse_args(
            ["--steps", "200", "--seeds", "1", "--only", "haco", "--main-out", str(out), "--out", str(abl), *extra]
        ),
        [0],
    )
    assert len(jobs) == 1 and "logsumexp" in " ".join(map(str, jobs[0].cmd))
    # ... and a run under --main-prefix whose config holds the flags is reused
    lse_dir = out / "runs" / "haco-lse-s0"
    lse_dir.mkdir(parents=True)
    lse_config = {"run": {"total_steps": 200}, "haco": {"conservative_action": "logsumexp", "use_intervention_q": True}}
    (lse_dir / "config.json").write_text(json.dumps(lse_config))
    (lse_dir / "summary.json").write_text(json.dumps(fake))
    base = ["--steps", "200", "--seeds", "1", "--only", "haco", "--main-out", str(out), "--out", str(abl)]
    reused = ablations.parse_args([*base, "--main-prefix", "haco-lse", *extra])
    assert ablations.build_jobs(reused, [0]) == [] and ablations.reusable_main_run(reused, 0) == str(lse_dir)
    other = ["--extra", "--haco.conservative_action logsumexp --haco.use_intervention_q false"]
    assert len(ablations.build_jobs(ablations.parse_args([*base, "--main-prefix", "haco-lse", *other]), [0])) == 1
    assert ablations.config_holds({"haco": {"use_intervention_q": True}}, ["--haco.use_intervention_q", "true"])
    assert not ablations.config_holds({"haco": {}}, ["--haco.cost_fn", "constant"])
    assert not ablations.config_holds({"haco": {"cost_fn": "constant"}}, ["--haco.cost_fn"])


@pytest.mark.slow
def test_main_haco_tiny_smoke(tmp_path):
    from experiments import main as main_script

    out = tmp_path / "main"
    assert main_script.main(["--steps", "200", "--seeds", "1", "--only", "haco", "--tiny", "--out", str(out)]) == 0
    summary = json.loads((out / "runs" / "haco-s0" / "summary.json").read_text())
    assert summary["env_steps"] == 200 and not summary["interrupted"]
    md = (out / "table.md").read_text()
    row = [line for line in md.splitlines() if line.startswith("| HACO | ours")][0]
    assert "| 1 |" in row and "| 200 |" in row


def test_an_interrupted_run_is_resumed_not_skipped(tmp_path):
    run_dir = tmp_path / "runs" / "haco-s0"
    run_dir.mkdir(parents=True)
    (run_dir / "metrics.csv").write_text("episode\n")
    (run_dir / "summary.json").write_text(json.dumps({"interrupted": True}))  # e.g. SIGTERM at a session's end
    job = haco_job(str(tmp_path), "haco", 0, 100)
    assert not job.done() and "--resume" in job.cmd
    (run_dir / "summary.json").write_text(json.dumps({"interrupted": False}))
    assert haco_job(str(tmp_path), "haco", 0, 100).done()


def test_main_iwr_tiny_smoke(tmp_path):
    import signal

    from experiments import main as main_script

    out = tmp_path / "main"
    argv = ["--il-steps", "150", "--il-warmup-rows", "0", "--seeds", "1", "--only", "iwr", "--tiny", "--out", str(out)]
    handlers = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    niceness = os.environ.get("RAY_worker_niceness")
    assert main_script.main(argv) == 0
    # the jobs ran on a local Ray (installed by [dev]); its SIGTERM / SIGINT handlers are gone again,
    # and so is the worker niceness the executor set for it
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == handlers
    assert os.environ.get("RAY_worker_niceness") == niceness
    summary = json.loads((out / "runs" / "iwr-s0" / "summary.json").read_text())
    assert summary["method"] == "iwr" and summary["env_steps"] == 150
    md = (out / "table.md").read_text()
    assert [line for line in md.splitlines() if line.startswith("| IWR | ours")]
    assert [line for line in md.splitlines() if line.startswith("| IWR | paper")]


def test_main_builds_il_jobs_with_the_papers_warm_up(tmp_path):
    """HG-DAgger / IWR: 30K warm-up demo rows (after the demos job) + 20K env steps by default;
    ``--il-warmup-rows 0``: neither the flags nor the wait; the table counts the warm-up rows."""
    from experiments import main as main_script

    demos = str(tmp_path / "demos.npz")
    args = main_script.parse_args(["--only", "hg-dagger,iwr", "--out", str(tmp_path / "m"), "--demos", demos])
    jobs = {job.name: job for job in main_script.build_jobs(args, [0])}
    assert set(jobs) == {"demos", "hg-dagger-s0", "iwr-s0"}
    for method in ("hg-dagger", "iwr"):
        job, section = jobs[f"{method}-s0"], method.replace("-", "_")
        flag = lambda name, cmd=job.cmd: cmd[cmd.index(name) + 1]
        assert flag("--run.total_steps") == "20000" and flag(f"--{section}.warmup_rows") == "30000"
        assert flag(f"--{section}.warmup_demos") == demos and job.after == ("demos",)
    args = main_script.parse_args(["--only", "iwr", "--il-warmup-rows", "0", "--il-steps", "50000", "--out", "x"])
    (job,) = main_script.build_jobs(args, [0])
    assert "--iwr.warmup_demos" not in job.cmd and job.after == () and "50000" in job.cmd
    run_dir = tmp_path / "m" / "runs" / "iwr-s0"
    run_dir.mkdir(parents=True)
    (run_dir / "summary.json").write_text(json.dumps(_fake_summary(3, 20_000, 10, 1.0, 0.0, 0.5)))
    (run_dir / "config.json").write_text(json.dumps({"iwr": {"warmup_demos": demos, "warmup_rows": 30_000}}))
    from experiments.common.table1 import il_summaries

    (found,) = il_summaries(str(tmp_path / "m"), "iwr", [0, 1])
    assert found["env_steps"] == 50_000


def test_main_builds_every_table1_baseline_job(tmp_path):
    """The six baselines of issue 13: one `haco train --method M` job per seed with its own budget,
    reported at --steps where it interacts; GAIL and CQL read the demos and wait for them."""
    from experiments import main as main_script

    out = str(tmp_path / "main")
    demos = str(tmp_path / "demos.npz")
    argv = ["--seeds", "2", "--only", "ppo-rs,sac-lag,ppo-lag,cpo,gail,cql", "--out", out, "--demos", demos]
    argv += [
        "--steps",
        "300",
        "--ppo-steps",
        "4000",
        "--sac-steps",
        "2000",
        "--gail-steps",
        "1000",
        "--cql-steps",
        "500",
    ]
    args = main_script.parse_args(argv)
    jobs = {job.name: job for job in main_script.build_jobs(args, [0, 1])}
    budgets = {"ppo-rs": 4000, "sac-lag": 2000, "ppo-lag": 4000, "cpo": 4000, "gail": 1000, "cql": 500}
    assert set(jobs) == {"demos"} | {f"{m}-s{s}" for m in budgets for s in (0, 1)}
    for method, steps in budgets.items():
        cmd = jobs[f"{method}-s1"].cmd
        flag = lambda name, cmd=cmd: cmd[cmd.index(name) + 1]
        assert flag("--method") == method and flag("--run.total_steps") == str(steps) and flag("--run.seed") == "1"
        if method == "cql":  # offline: gradient steps, no env-step report
            assert "--run.report_at" not in cmd
        else:
            assert flag("--run.report_at") == "300"
        demo_flag = f"--{method}.demos"
        assert (demo_flag in cmd) == (method in ("gail", "cql"))
        assert jobs[f"{method}-s1"].after == (("demos",) if method in ("gail", "cql") else ())
        if method in ("gail", "cql"):
            assert os.path.abspath(flag(demo_flag)) == os.path.abspath(demos)


def test_main_table_rows_of_offline_and_no_human_baselines(tmp_path):
    """CQL's training data is its demo rows; the no-human rows are read at --steps and at the end."""
    from experiments import main as main_script

    runs = tmp_path / "main" / "runs"
    cql = {**_fake_summary(None, 0, 0, 150.0, 2.0, 0.2), "offline": {"demos": "d.npz", "demo_rows": 36000}}
    cpo = {**_fake_summary(40, 1000, 0, 200.0, 1.0, 0.5), "reports": {"300": _fake_summary(12, 300, 0, 90.0, 3.0, 0.1)}}
    # a run interrupted after the report step: its report counts, its partial end does not
    ppo_lag = {**_fake_summary(30, 600, 0, 80.0, 2.0, 0.9), "interrupted": True}
    ppo_lag["reports"] = {"300": _fake_summary(9, 300, 0, 70.0, 2.0, 0.3)}
    for name, summary in (("cql-s0", cql), ("cpo-s0", cpo), ("ppo-lag-s0", ppo_lag)):
        (runs / name).mkdir(parents=True)
        (runs / name / "summary.json").write_text(json.dumps(summary))
    args = main_script.parse_args(["--seeds", "1", "--steps", "300", "--out", str(tmp_path / "main")])
    from experiments.common.table1 import build_rows

    rows = {(r.method, r.note): r for r in build_rows(args.out, args.steps, [0]) if r.source == "ours"}
    assert rows[("CQL", "offline")].stats["env_steps"]["mean"] == 36000
    assert rows[("CPO", "at 300 steps")].stats["test_success"]["mean"] == pytest.approx(0.1)
    assert rows[("CPO", "end of training")].stats["test_success"]["mean"] == pytest.approx(0.5)
    assert rows[("PPO-Lag", "at 300 steps")].stats["test_success"]["mean"] == pytest.approx(0.3)
    assert rows[("PPO-Lag", "end of training")].n == 0


def test_failure_modes_classify_how_an_episode_ended(tmp_path):
    from experiments.probes import failure_modes as fm

    still, moving = np.r_[np.full(50, 8.0), np.zeros(100)], np.full(150, 3.0)
    brake, push, none = np.full(150, -0.8), np.full(150, 0.5), np.zeros(150)
    touching, free = np.ones(150, bool), np.zeros(150, bool)

    def kind(speed, accel, contact, arrived=False, off_road=False):
        return fm.classify(speed, accel, contact, arrived, off_road, window=100, stop_speed=0.5)

    assert kind(still, brake, free, arrived=True) == "arrived" and kind(still, brake, free, off_road=True) == "off-road"
    assert kind(moving, push, free) == "slow" and kind(still, brake, touching) == "stopped, braking"
    assert kind(still, push, touching) == "stopped, pinned" and kind(still, none, free) == "stopped, idle"
    # only the last window counts: a stop long ago that the car drove off from is no stop
    assert kind(np.r_[np.zeros(100), np.full(100, 2.0)], brake[:1].repeat(200), free[:1].repeat(200)) == "slow"

    # a car that brakes at full lock from the start comes to rest and stays there, on a real scene
    from haco_jax.envs import EnvConfig, make_env

    # (vehicle v1: with v2's reverse gear a brake held at standstill backs the car off the start)
    cfg = EnvConfig(split="test", horizon=80, lidar_beams=16, traffic_density=0.0, obstacle_probability=0.0)
    env = make_env(cfg.replace(vehicle="v1"))
    row = fm.drive(lambda obs: np.array([-1.0, 1.0], np.float32), env, 0, window=20, stop_speed=0.5)
    assert row["class"] == "stopped, braking" and row["length"] == 80, row
    assert 0 < row["final_stop_step"] < 60 and row["held_accel"] == -1.0 and row["held_abs_steer"] == 1.0
    # on this empty road the expert drives the stopped car off again (the probe can find a way out)
    brake_at_full_lock = lambda obs: np.array([-1.0, 1.0], np.float32)  # noqa: E731
    assert fm.expert_progress(brake_at_full_lock, env, 0, handover_step=row["final_stop_step"] + 5, steps=60) > 20


def test_takeover_reasons_tally_the_trigger_of_each_takeover_start():
    from experiments.probes import takeover_reasons as tr

    assert tr.start_reason("start:danger:collision:urgent") == ("danger:collision", True)
    assert tr.start_reason("start:deviation") == ("deviation", False)
    with pytest.raises(ValueError):
        tr.start_reason("hold")
    rows = [
        dict(steps=100, takeover_steps=30, starts={"deviation": 3, "slow": 1}, reflexes=0, arrived=True, cost=0.0),
        dict(steps=100, takeover_steps=10, starts={"danger:collision": 1}, reflexes=1, arrived=False, cost=2.0),
    ]
    s = tr.summarise(rows)
    assert s["takeover_rate"] == 0.2 and s["starts_per_100"] == 2.5 and s["mean_takeover_length"] == 8.0
    assert s["starts"]["deviation"] == 3 and s["start_share"]["slow"] == 0.2 and s["reflex_share"] == 0.2
    assert s["arrival_rate"] == 0.5 and s["mean_cost"] == 1.0

    # a car held at full steering lock is taken over on a real scene, and every start has a trigger
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.human import GateConfig, make_gate

    env = make_env(EnvConfig(split="train", horizon=60, lidar_beams=16, traffic_density=0.0, obstacle_probability=0.0))
    row = tr.drive(lambda obs: np.array([0.5, 1.0], np.float32), env, make_gate(GateConfig(seed=0)), 0)
    assert row["steps"] == 60 and row["takeover_steps"] > 20, row
    assert sum(row["starts"].values()) >= 1 and set(row["starts"]) <= set(tr.REASONS), row
    assert len(row["deviation_starts"]) == row["starts"].get("deviation", 0)
    assert all(0.0 <= d["steer_share"] <= 1.0 for d in row["deviation_starts"])


def test_deviation_anatomy_takes_a_deviation_start_apart():
    from experiments.probes import deviation_anatomy as da
    from haco_jax.envs import EnvConfig, make_env
    from haco_jax.human.expert import ExpertDriver

    env = make_env(EnvConfig(split="train", horizon=60, lidar_beams=16, traffic_density=0.0, obstacle_probability=0.0))
    env.reset(seed=0)
    expert = ExpertDriver()
    assert expert.changing_lane is False  # before its first act
    expert.reset(env)
    expert.act(env)
    assert isinstance(expert.changing_lane, bool)

    watch = da.DeviationWatch(window=4, lookback=6, steer_weight=2.0, accel_weight=0.5, lidar_range=50.0)
    for k in range(6):  # the agent steers 0.5 more than the expert, accelerates 0.4 less; a lane change at k=1
        watch.observe(np.array([0.1, 0.6]), np.array([0.5, 0.1]), expert_changing_lane=(k == 1))
    rec = watch.on_start(env)
    # per step: steer (2 * 0.5)^2 = 1.0, accel (0.5 * 0.4)^2 = 0.04
    np.testing.assert_allclose(rec["steer_share"], 1.0 / 1.04)
    assert rec["expert_abs_steer"] == pytest.approx(0.1) and rec["agent_abs_steer"] == pytest.approx(0.6)
    assert rec["expert_lane_change"] is True  # step 1 is within the 6-step lookback
    assert rec["leader_gap_m"] == float("inf") and rec["leader_beyond_lidar"]  # an empty road
    assert 0.0 <= rec["lane_offset_fraction"] < 0.5 and rec["heading_error_rad"] >= 0.0
    for _ in range(6):  # the lane change has left the lookback
        watch.observe(np.array([0.1, 0.6]), np.array([0.5, 0.1]), expert_changing_lane=False)
    assert watch.on_start(env)["expert_lane_change"] is False

    s = da.summarise_starts([rec, {**rec, "expert_lane_change": False, "steer_share": 0.5}])
    assert s["n"] == 2 and s["expert_lane_change_share"] == 0.5
    assert s["unseen_leader_share_of_lane_changes"] == 1.0
    assert s["steer_share"] == pytest.approx(0.5 * (1.0 / 1.04 + 0.5))
    assert da.summarise_starts([]) == {"n": 0}


def test_expert_posture_measures_the_experts_own_lane_keeping(tmp_path):
    from experiments.probes import deviation_anatomy as da
    from haco_jax.envs import EnvConfig, make_env

    env = make_env(EnvConfig(split="train", horizon=40, lidar_beams=16, traffic_density=0.0, obstacle_probability=0.0))
    r = da.expert_posture(env, 1)
    assert 0 < r["steps"] <= 40
    # on an empty road the expert keeps to its lane's centre
    assert r["lane_offset_fraction"]["mean"] < 0.1 and r["heading_error_rad"]["p90"] < 0.2
    assert 0.0 <= r["abs_steer"]["mean"] <= 1.0

    assert da.main(["--episodes", "1", "--out", str(tmp_path)]) == 0
    written = json.loads((tmp_path / "expert_posture.json").read_text())
    assert written["config"]["episodes"] == 1 and written["steps"] > 0
    with pytest.raises(SystemExit):
        da.main(["--episodes", "0"])


def test_check_expert_takes_the_experts_range(tmp_path):
    from experiments import check_expert

    out = check_expert.main(["--scenes", "1", "--perception-m", "50", "--quiet", "--out", str(tmp_path / "e.json")])
    assert out["expert"]["perception_m"] == 50.0 and len(out["episodes"]) == 1
    assert json.loads((tmp_path / "e.json").read_text())["expert"]["perception_m"] == 50.0
    with pytest.raises(SystemExit):
        check_expert.main(["--scenes", "1", "--perception-m", "0", "--quiet", "--out", str(tmp_path / "x.json")])


def test_dagger_ceiling_writes_its_rounds_policy_and_curve_and_skips_when_finished(tmp_path, capsys):
    from experiments import dagger_ceiling
    from haco_jax.runs.policy_file import load_policy, stored_env_config

    out = tmp_path / "v1"
    argv = ["--out", str(out), "--round-steps", "60", "--betas", "1,0.5", "--grad-steps", "20"]
    argv += ["--final-grad-steps", "10", "--eval-episodes", "1", "--eval-rounds", "1", "--env.horizon", "40"]
    argv += ["--env.lidar_beams", "16", "--env.observation", "v1"]
    assert dagger_ceiling.main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["observation"] == "v1" and s["obs_dim"] == 20 + 16 and s["finished"]
    assert [r["labels"] for r in s["rounds"]] == [60, 120]
    assert s["rounds"][0]["test_success"] is None  # not in --eval-rounds
    last = s["rounds"][1]
    assert 0.0 <= last["test_success"] <= 1.0 and last["test_cost"] >= 0.0 and "test_pinned_rate" in last
    policy = load_policy(str(out / "policy.msgpack"))
    assert policy.obs_dim == 36 and stored_env_config(policy).observation == "v1"
    assert (out / "curve.png").stat().st_size > 0
    capsys.readouterr()
    assert dagger_ceiling.main(argv) == 0  # finished: skipped
    assert "skipped" in capsys.readouterr().out
    # v2 (the default) has the perception block; bad flags stop before any work
    v2 = dagger_ceiling.main([*argv[:-2], "--out", str(tmp_path / "v2"), "--eval-rounds", "0"])
    assert v2 == 0 and json.loads((tmp_path / "v2" / "summary.json").read_text())["obs_dim"] == 20 + 16 + 32
    with pytest.raises(SystemExit):
        dagger_ceiling.main(["--betas", "1,2"])
    with pytest.raises(SystemExit):
        dagger_ceiling.main(["--eval-rounds", "9"])
    assert dagger_ceiling.main(["--out", str(tmp_path / "x"), "--env.observation", "v9"]) == 2


def test_tables_read_every_seed_on_disk_not_only_the_invocations(tmp_path):
    """A ``--table-only`` (or any) invocation with ``--seeds 1`` still counts the runs earlier
    invocations left under other seeds; a folder without a ``-s<k>`` suffix adds none."""
    from experiments import ablations
    from experiments import main as main_script
    from experiments.common.tables import table_seeds

    out = tmp_path / "main"
    for seed, success in ((0, 0.25), (3, 0.75)):
        run_dir = out / "runs" / f"haco-s{seed}"
        run_dir.mkdir(parents=True)
        (run_dir / "config.json").write_text(json.dumps({"run": {"total_steps": 200}}))
        (run_dir / "summary.json").write_text(json.dumps(_fake_summary(1, 200, 50, 100.0, 0.5, success)))
    (out / "runs" / "expert").mkdir()
    (out / "runs" / "sac-s7.log").write_text("")  # a file, not a run folder
    assert table_seeds([1], str(out / "runs"), str(tmp_path / "absent")) == [0, 1, 3]
    table_only = ["--only", "haco", "--seeds", "1", "--steps", "200", "--table-only"]
    assert main_script.main([*table_only, "--out", str(out)]) == 0
    assert (
        "| HACO | ours | 2 | 1.00 ± 0.00 | 200 ± 0 | 50 ± 0 | 100.00 ± 0.00 | 0.50 ± 0.00 | 0.50 ± 0.25 |"
        in (out / "table.md").read_text()
    )
    abl = tmp_path / "abl"
    base = ["--steps", "200", "--seeds", "1", "--only", "haco", "--main-out", str(out), "--out", str(abl)]
    assert ablations.main([*base, "--table-only"]) == 0
    assert "| HACO | ours | 2 |" in (abl / "table.md").read_text()
    assert "haco-s{0,3}" in (abl / "table.md").read_text()
    read = [str(out / "runs" / "haco-s0"), str(out / "runs" / "haco-s3")]
    assert json.loads((abl / "runs.json").read_text())["haco"] == read


def test_intervention_share_measures_how_much_q_int_moves_the_actor():
    """Hand-made critics: a Q_int that is flat or tiny changes no choice; one that is the proxy
    Q's negative twice over flips every choice and points with it; then a tiny HACO state."""
    from experiments.probes.intervention_share import measure, share_numbers
    from haco_jax.config import HACOConfig
    from haco_jax.learners import haco as haco_learner

    rng = np.random.default_rng(0)
    q, grad = rng.normal(size=(50, 8)), rng.normal(size=(50, 2))
    flat = share_numbers(q, np.zeros_like(q), grad, np.zeros_like(grad))
    assert flat["q_int_spread"] == 0.0 and flat["spread_ratio"] == 0.0 and flat["choice_changed"] == 0.0
    assert flat["grad_ratio"] == 0.0 and flat["actions_per_state"] == 8
    small = share_numbers(q, 1e-6 * q, grad, 1e-6 * grad)
    assert small["choice_changed"] == 0.0 and small["spread_ratio"] == pytest.approx(1e-6)
    assert small["grad_agree"] == 0.0  # Q_int rising with Q: -dQc/da opposes dQ/da
    flipped = share_numbers(q, 2 * q, grad, -2 * grad)  # Q - Qc = -Q: the worst becomes the best
    assert flipped["choice_changed"] == 1.0 and flipped["grad_agree"] == 1.0
    assert flipped["spread_ratio"] == pytest.approx(2.0) and flipped["grad_ratio"] == pytest.approx(2.0)
    state = haco_learner.create(HACOConfig(hidden_sizes=(16, 16), batch_size=8, matmul_dtype="float32"), 5, 2, seed=1)
    out = measure(state, rng.normal(size=(30, 5)).astype(np.float32), candidates=6)
    assert out["rows"] == 30 and out["actions_per_state"] == 7
    assert out["q_spread"] > 0 and out["q_int_spread"] > 0 and 0 <= out["choice_changed"] <= 1

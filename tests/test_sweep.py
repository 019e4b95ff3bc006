"""``haco sweep``: the spec, the skip / resume rules, the lock wait, progress lines, and sweeps on a
local Ray (a 2-trial sweep in which one trial's worker is SIGKILLed after its first checkpoint,
then the same sweep again, which runs nothing).

Ray is installed by ``[dev]``, so the Ray tests run in the default suite (no skip when it is
missing: they fail). The Ray instance is the sweep subprocess's own (``--num-cpus 2``, no
dashboard) and stops with it.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from experiments.common.jobs import TINY_HACO
from haco_jax.cli import commands as cli
from haco_jax.runs.lock import LOCK_NAME, RunLock
from haco_jax.sweep import SpecError, Trial, load_spec, parse_spec, train_trial
from haco_jax.sweep.progress import TrialProgress
from haco_jax.sweep.worker import TrialFailed, wait_for_lock
from tests.run_helpers import WALL_CLOCK_COLUMNS, eval_record, metrics_rows

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The tiny HACO flags of the experiment smoke tests, 200 steps in episodes of at most 50 steps
# (so metrics.csv has rows), a checkpoint every 100 steps, no periodic evaluation.
TINY = [*TINY_HACO, "--run.total_steps", "200", "--env.horizon", "50", "--run.checkpoint_every", "100"]
TINY += ["--run.eval_every", "0", "--run.final_eval_episodes", "1"]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu", "SDL_VIDEODRIVER": "offscreen", "SDL_AUDIODRIVER": "dummy"}


def write_spec(path, **spec):
    path.write_text(json.dumps(spec))
    return str(path)


# ------------------------------------------------------------------------------ the spec (no Ray)
def test_spec_grid_names_flags_and_dry_run(tmp_path, capsys):
    spec = parse_spec(
        {
            "run_root": str(tmp_path / "runs"),
            "methods": ["haco", "sac-rs"],
            "seeds": 2,
            "flags": "--run.total_steps 300",
            "variants": {"base": [], "cc": ["--haco.cost_fn", "constant"]},
            "method_flags": {"sac-rs": ["--run.total_steps", "500"]},
            "cpus_per_trial": 0.5,
        }
    )
    trials = spec.trials()
    names = [t.name for t in trials]
    assert names == [f"{m}-{v}-s{s}" for m in ("haco", "sac-rs") for v in ("base", "cc") for s in (0, 1)]
    t = trials[-1]
    assert t.cmd[3:11] == ["train", "--run.name", "sac-rs-cc-s1", "--run.run_root", str(tmp_path / "runs")] + [
        "--run.seed",
        "1",
        "--method",
    ]
    assert t.cmd[-2:] == ["--haco.cost_fn", "constant"] and t.total_steps == 500 and trials[0].total_steps == 300
    assert t.run_dir == str(tmp_path / "runs" / "sac-rs-cc-s1") and t.log_path == t.run_dir + ".log"
    assert spec.cpus_per_trial == 0.5 and spec.max_retries == 3
    # without variants: <method>-s<seed>; TOML reads the same
    toml = tmp_path / "s.toml"
    toml.write_text(f'run_root = "{tmp_path / "r"}"\nmethods = ["haco"]\nseeds = [3]\n')
    assert [t.name for t in load_spec(str(toml)).trials()] == ["haco-s3"]
    assert cli.main(["sweep", str(toml), "--dry-run"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("haco-s3: start: ") and "--run.seed 3" in out[0]


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"methods": ["haco"]}, "'seeds' is required"),
        ({"methods": ["haco"], "seeds": 1, "sedes": 2}, "unknown keys ['sedes']"),
        ({"methods": ["dqn"], "seeds": 1}, "methods must be a non-empty list"),
        ({"methods": ["haco"], "seeds": [0, 0]}, "seeds repeat"),
        ({"methods": ["haco"], "seeds": 1, "cpus_per_trial": 0}, "cpus_per_trial must be a number > 0"),
        ({"methods": ["haco"], "seeds": 1, "flags": ["--run.seed", "4"]}, "['--run.seed'] are set by the sweep"),
        ({"methods": ["haco"], "seeds": 1, "flags": ["--haco.nope", "1"]}, "trial haco-s0:"),
        ({"methods": ["haco"], "seeds": 1, "flags": ["--haco.batch_size", "-3"]}, "trial haco-s0:"),
        ({"methods": ["haco"], "seeds": 1, "variants": {"a b": []}}, "variant names"),
    ],
)
def test_a_bad_spec_is_one_error_line(tmp_path, capsys, spec, message):
    path = write_spec(tmp_path / "bad.json", **spec)
    with pytest.raises(SpecError, match=None) as err:
        load_spec(path)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert cli.main(["sweep", path]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("haco: error: ") and message in lines[0]


def test_unreadable_specs_are_one_error_line(tmp_path, capsys):
    bad_toml = tmp_path / "s.toml"
    bad_toml.write_text("methods = [haco\n")
    for path, message in (
        (str(bad_toml), "not valid TOML"),
        (str(tmp_path / "missing.json"), "cannot read the sweep spec"),
        (write_spec(tmp_path / "s.yaml", methods=["haco"], seeds=1), "a .json or .toml file"),
    ):
        assert cli.main(["sweep", path]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], lines


# ------------------------------------------------------------------------------ skip / resume / lock
def test_finished_trials_are_skipped_and_interrupted_ones_resumed(tmp_path):
    trial = train_trial("haco-s0", str(tmp_path), 0, ["--method", "haco"])
    assert not trial.done() and "--resume" not in trial.command()
    os.makedirs(trial.run_dir)
    (tmp_path / "haco-s0" / "metrics.csv").write_text("episode,env_steps\n1,100\n")
    (tmp_path / "haco-s0" / "summary.json").write_text(json.dumps({"interrupted": True}))
    assert not trial.done() and trial.command()[-2:] == ["--resume", trial.run_dir]
    (tmp_path / "haco-s0" / "summary.json").write_text(json.dumps({"interrupted": False}))
    assert trial.done()


HOLD = "import sys, time; from haco_jax.runs.lock import RunLock; lock = RunLock(sys.argv[1]).acquire(); print(1)"


def test_a_retry_waits_for_a_live_writer_and_passes_a_dead_ones_lock(tmp_path):
    run_dir = str(tmp_path / "run")
    holder = subprocess.Popen([sys.executable, "-u", "-c", HOLD + "; time.sleep(60)", run_dir], stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == b"1"
        with pytest.raises(TrialFailed, match="still in use by pid"):
            wait_for_lock(run_dir, timeout_s=0.3, poll_s=0.05)  # a live writer is never overridden
    finally:
        holder.kill()
        holder.wait()
    assert os.path.exists(os.path.join(run_dir, LOCK_NAME))  # left behind by the killed writer
    wait_for_lock(run_dir, timeout_s=0.3, poll_s=0.05)  # its process is gone: haco train takes it over
    with RunLock(run_dir):
        pass
    # another host's lock: removed only when Ray says that node is dead
    with open(os.path.join(run_dir, LOCK_NAME), "w") as f:
        json.dump({"pid": 1, "host": "gone-node", "started": "?"}, f)
    with pytest.raises(TrialFailed):
        wait_for_lock(run_dir, timeout_s=0.2, poll_s=0.05, dead_hosts=lambda: set())
    wait_for_lock(run_dir, timeout_s=0.2, poll_s=0.05, dead_hosts=lambda: {"gone-node"})
    assert not os.path.exists(os.path.join(run_dir, LOCK_NAME))


def test_progress_lines_started_every_10_percent_and_finished(tmp_path):
    run_dir = tmp_path / "haco-s0"
    run_dir.mkdir()
    trial = Trial("haco-s0", ["python"], str(run_dir / "summary.json"), str(run_dir) + ".log", (), str(run_dir), 1000)
    lines = []
    progress = TrialProgress(trial, lines.append)
    progress.poll()
    assert lines == []  # not started yet
    (tmp_path / "haco-s0.log").write_text("$ python -m haco_jax.cli train --run.name haco-s0\n")
    (tmp_path / "haco-s0.trial.json").write_text(json.dumps({"child_pid": 7, "host": "h", "started": time.time()}))
    (run_dir / "metrics.csv").write_text("episode,env_steps,wall_s\n")
    progress.poll()
    assert len(lines) == 1 and lines[0].endswith("haco-s0: started (pid 7 on h)")
    for steps in (50, 120, 150, 260):
        with open(run_dir / "metrics.csv", "a") as f:
            f.write(f"1,{steps},1.0\n")
        progress.poll()
    assert len(lines) == 3, lines  # 10% and 20%; 150 is still in the 10% band
    assert "120/1,000 env steps (12%), elapsed " in lines[1] and ", ETA " in lines[1] and "ETA ?" not in lines[1]
    assert "260/1,000 env steps (26%)" in lines[2]
    progress.finished("ok")
    assert lines[-1].split("] ")[1].startswith("haco-s0: ok at 260 env steps in ")


# ------------------------------------------------------------------------------ sweeps on local Ray
def run_sweep(spec_path, timeout=420):
    cmd = [sys.executable, "-m", "haco_jax.cli", "sweep", spec_path, "--num-cpus", "2"]
    return subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def killed_sweep(tmp_path_factory):
    """A 2-trial sweep on local Ray (the same tiny run twice, as variants ``killed`` and
    ``intact``); the worker of ``haco-killed-s0`` is SIGKILLed once its first checkpoint is there."""
    import ray  # noqa: F401  (installed by [dev]: a missing Ray fails these tests)

    tmp = tmp_path_factory.mktemp("sweep")
    spec = write_spec(
        tmp / "spec.json",
        run_root=str(tmp / "runs"),
        methods=["haco"],
        seeds=[0],
        variants={"killed": [], "intact": []},
        flags=TINY,
    )
    killed = tmp / "runs" / "haco-killed-s0"
    proc = subprocess.Popen(
        [sys.executable, "-m", "haco_jax.cli", "sweep", spec, "--num-cpus", "2"],
        cwd=REPO,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    killed_pid = None
    try:
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None:
            if (killed / "checkpoints" / "100").is_dir():
                killed_pid = json.loads((tmp / "runs" / "haco-killed-s0.trial.json").read_text())["worker_pid"]
                os.kill(killed_pid, signal.SIGKILL)
                break
            time.sleep(0.1)
        out, _ = proc.communicate(timeout=420)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {"spec": spec, "out": out, "rc": proc.returncode, "root": tmp / "runs", "killed_pid": killed_pid}


def test_two_trial_sweep_on_local_ray_with_progress_lines(killed_sweep):
    out = killed_sweep["out"]
    assert killed_sweep["rc"] == 0, out
    assert "sweep done: 2 ran, 0 skipped, 0 did not finish" in out
    for name in ("haco-killed-s0", "haco-intact-s0"):
        summary = json.loads((killed_sweep["root"] / name / "summary.json").read_text())
        assert summary["env_steps"] == 200 and not summary["interrupted"]
        assert f"{name}: started (pid " in out and f"{name}: ok at 200 env steps in " in out
        assert re.search(rf"{name}: \d+/200 env steps \(\d+%\), elapsed \S+, ETA \S+\n", out), out
        # the trial ran at the driver's priority, not at Ray's worker niceness 15
        info = json.loads((killed_sweep["root"] / f"{name}.trial.json").read_text())
        assert info["niceness"] == os.nice(0), info
    assert "\r" not in out  # progress lines, no bars


def test_a_killed_worker_is_retried_and_resumes_to_the_same_metrics(killed_sweep):
    out, root = killed_sweep["out"], killed_sweep["root"]
    assert killed_sweep["killed_pid"] is not None, out
    assert "haco-killed-s0: started again (attempt 2, resuming)" in out, out
    commands = [line for line in (root / "haco-killed-s0.log").read_text().splitlines() if line.startswith("$ ")]
    assert len(commands) == 2 and "--resume" in commands[1] and "--resume" not in commands[0]
    killed, intact = root / "haco-killed-s0", root / "haco-intact-s0"
    assert len(metrics_rows(killed)) >= 4
    assert metrics_rows(killed) == metrics_rows(intact)
    assert eval_record(killed) == eval_record(intact)

    def summary(run_dir):
        s = json.loads((run_dir / "summary.json").read_text())
        return {k: v for k, v in s.items() if k not in WALL_CLOCK_COLUMNS}

    assert summary(killed) == summary(intact)


def test_a_second_sweep_of_the_same_spec_runs_nothing(killed_sweep):
    root = killed_sweep["root"]
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file() and not p.name.endswith(".trial.json")}
    result = run_sweep(killed_sweep["spec"])
    assert result.returncode == 0, result.stdout + result.stderr
    assert "sweep done: 0 ran, 2 skipped, 0 did not finish" in result.stdout
    after = {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file() and not p.name.endswith(".trial.json")}
    assert after == before

"""What scripts rely on from ``haco``: exit statuses (0 finished, 130/143 interrupted and saved, 2
usage, 1 error), a dead stdout pipe that fails nothing, usage errors before JAX or the env is
imported, the resume hint in the form the run was started with, and complete help texts."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap

import pytest

from haco_jax import exit_codes
from haco_jax.cli import commands as cli
from haco_jax.config.flags import SECTIONS

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = {**os.environ, "PYTHONPATH": REPO + os.pathsep + os.environ.get("PYTHONPATH", "")}


def tiny_flags(root, name="r", total_steps=30):
    """``haco train`` flags of a small SafeDriving run (no evaluations, tiny networks)."""
    return ["--run.run_root", str(root), "--run.name", name, "--run.total_steps", str(total_steps),
            "--run.eval_every", "0", "--run.final_eval_episodes", "0", "--run.progress", "false",
            "--run.tensorboard", "false", "--haco.hidden_sizes", "8,8", "--haco.batch_size", "4",
            "--haco.learning_starts", "10"]  # fmt: skip


def help_text(argv, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 0
    return capsys.readouterr().out


def test_help_lists_every_section_the_exit_statuses_and_whole_sentences(capsys):
    top = " ".join(help_text(["--help"], capsys).split())
    assert f"The config sections (--<section>.<field>): {', '.join(SECTIONS)}." in top  # cpo was missing
    train = help_text(["train", "--help"], capsys)
    flat = " ".join(train.split())
    assert "exit status: 0 finished; 130 interrupted by Ctrl-C and saved (143 SIGTERM, 129 SIGHUP" in flat
    # --run.report_at, once cut at "e.g."
    assert "e.g. SAC-RS at HACO's 30K budget in a 200K run; a step at or beyond the end is the final eval." in flat
    assert "exit status: 0 finished" in " ".join(help_text(["drive", "--help"], capsys).split())


def test_exit_code_table():
    assert exit_codes.interrupted_code(signal.SIGINT) == exit_codes.interrupted_code(None) == 130
    assert exit_codes.interrupted_code(signal.SIGTERM) == 143 and exit_codes.interrupted_code(signal.SIGHUP) == 129
    assert all(exit_codes.is_interrupted(c) for c in (129, 130, 143))
    assert not any(exit_codes.is_interrupted(c) for c in (0, 1, 2, -15))


def test_the_resume_hint_has_the_form_the_run_was_started_with(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = str(tmp_path / "runs" / "haco")
    monkeypatch.setenv("MAKELEVEL", "1")  # set by make for its recipes: `make run` started it
    assert cli.resume_command(run) == 'make run ARGS="--resume runs/haco"'
    monkeypatch.delenv("MAKELEVEL")
    monkeypatch.setattr("shutil.which", lambda name: "/usr/bin/haco")
    assert cli.resume_command(run) == "haco train --resume runs/haco"
    assert cli.resume_command(run, drive=True) == "haco drive --resume runs/haco"
    monkeypatch.setattr("shutil.which", lambda name: None)
    assert cli.resume_command("/elsewhere/x") == f"{sys.executable} -m haco_jax.cli train --resume /elsewhere/x"


def test_interrupted_runs_exit_128_plus_the_signal_and_a_finished_one_0(tmp_path, monkeypatch, capsys, ctrl_c):
    """One run stopped by SIGTERM (143), resumed and stopped by Ctrl-C (130), resumed to the end (0)."""
    from haco_jax.loop import Trainer

    step_once, at = Trainer.step_once, {}

    def step_then_signal(self):
        step_once(self)
        if self.counters.env_steps == at.get("step"):
            os.kill(os.getpid(), at["signal"])

    monkeypatch.setattr(Trainer, "step_once", step_then_signal)
    at.update(step=12, signal=signal.SIGTERM)
    assert cli.main(["train", *tiny_flags(tmp_path)]) == 143
    out = capsys.readouterr().out
    assert "interrupted: continue with " in out and "--resume" in out
    at.update(step=20, signal=signal.SIGINT)
    assert cli.main(["train", "--resume", str(tmp_path / "r")]) == 130
    assert json.load(open(tmp_path / "r" / "summary.json"))["env_steps"] == 20
    at.clear()
    assert cli.main(["train", "--resume", str(tmp_path / "r")]) == 0
    summary = json.load(open(tmp_path / "r" / "summary.json"))
    assert not summary["interrupted"] and summary["env_steps"] == 30
    check_a_committed_run_folder(tmp_path / "r", tmp_path / "committed", capsys)
    # every checkpoint damaged (orbax then logs a warning per file): one line each, exit 2
    for step in (tmp_path / "r" / "checkpoints").iterdir():
        (step / "_CHECKPOINT_METADATA").unlink()
        (step / "meta" / "metadata").write_text("garbage")
    capsys.readouterr()
    for argv, instead in ((["train", "--resume", str(tmp_path / "r"), "--run.total_steps", "40"], "--run.name NEW"),
                          (["eval", "--checkpoint", str(tmp_path / "r"), "--episodes", "1"], "--policy")):  # fmt: skip
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "no intact checkpoint" in err and instead in err, err
    assert not list((tmp_path / "r").glob("eval_*.json"))


def check_a_committed_run_folder(run, committed, capsys):
    """``run`` without its checkpoints (as results/**/runs/* are committed): ``haco eval
    --checkpoint`` evaluates its policy.msgpack, ``haco plot --q-map`` draws its critics.msgpack;
    without critics.msgpack the Q map says what is missing and what to run, before any work."""
    shutil.copytree(run, committed, ignore=shutil.ignore_patterns("checkpoints"))
    assert (committed / "critics.msgpack").stat().st_size > 0
    capsys.readouterr()
    assert cli.main(["eval", "--checkpoint", str(committed), "--episodes", "1"]) == 0
    assert "evaluating its final policy" in capsys.readouterr().out
    assert json.load(open(committed / "eval_policy_test.json"))["episodes"] == 1
    assert cli.main(["plot", "--q-map", str(committed), "--grid", "3", "--states", "2"]) == 0
    assert (committed / "qmap.png").stat().st_size > 0
    (committed / "critics.msgpack").unlink()
    capsys.readouterr()
    assert cli.main(["plot", "--q-map", str(committed)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no critics.msgpack" in err and "rerun" in err, err


def test_a_finished_run_piped_into_head_exits_0_without_a_traceback(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "haco_jax.cli", "train", *tiny_flags(tmp_path)], cwd=REPO,
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline().startswith("run folder: ")
    proc.stdout.close()  # `| head -1`: the summary is printed into a closed pipe
    err = proc.stderr.read()
    assert proc.wait(timeout=600) == 0, err
    assert "Traceback" not in err and "BrokenPipeError" not in err
    assert not json.load(open(tmp_path / "r" / "summary.json"))["interrupted"]


# Each command fails in one line, exit 2, and has imported neither JAX nor highway-env by then.
NO_HEAVY_IMPORTS = textwrap.dedent(
    """
    import json, sys
    from haco_jax.cli import main
    rc = main(json.loads(sys.argv[1]))
    heavy = [m for m in ("jax", "highway_env", "pygame", "orbax") if m in sys.modules]
    print(json.dumps({"rc": rc, "heavy": heavy}))
    """
)


def usage_cases(tmp):
    run = tmp / "runs" / "done"
    return [
        (["train", "--run.total_steps", "abc"], "expected a int"),
        (["train", "--haco.gamma", "3"], "gamma"),
        (["train", "--bogus"], "unrecognized arguments"),
        (["train", "--run.run_root", str(tmp / "runs"), "--run.name", "done"], "already holds a run"),
        (["train", "--resume", str(tmp / "nothing")], "not a run folder"),
        (["train", "--run.run_root", str(run / "config.json"), "--run.name", "x"], "is a file"),
        (["eval", "--checkpoint", str(tmp)], "neither a run folder nor a checkpoint"),
        (["eval", "--policy", str(tmp / "missing.msgpack")], "no such policy file"),
        (["eval", "--policy", str(run / "policy.msgpack"), "--out", str(tmp / "no" / "dir" / "x.json")], "--out"),
        (["eval", "--checkpoint", str(run), "--episodes", "0"], "--episodes"),
        (["plot", "--q-map", str(tmp / "nothing")], "neither a run folder nor a checkpoint"),
    ]


def test_usage_errors_come_before_jax_and_the_env_are_imported(tmp_path):
    run = tmp_path / "runs" / "done"
    run.mkdir(parents=True)
    for name in ("config.json", "metrics.csv", "policy.msgpack"):
        (run / name).write_text("{}" if name == "config.json" else "")
    for argv, message in usage_cases(tmp_path):
        proc = subprocess.run([sys.executable, "-c", NO_HEAVY_IMPORTS, json.dumps(argv)], cwd=REPO, env=ENV,
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        err = proc.stderr.strip()
        assert result == {"rc": 2, "heavy": []}, (argv, result, err)
        assert len(err.splitlines()) == 1 and err.startswith("haco: error: ") and message in err, (argv, err)


def run_on_a_read_only_folder(folder, argv):
    """``main(argv)`` in a subprocess that sees ``folder`` read-only (``chmod`` for a normal user;
    as root, which ignores modes, a read-only bind mount in a user namespace): ``(rc, heavy
    modules imported, stderr)``."""
    command = [sys.executable, "-c", NO_HEAVY_IMPORTS, json.dumps(argv)]
    if os.geteuid() != 0:
        os.chmod(folder, 0o555)
    else:
        if shutil.which("unshare") is None or subprocess.run(["unshare", "-rm", "true"]).returncode != 0:
            pytest.skip("root without user namespaces: no way to make a read-only folder here")
        mount = 'mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" && shift && exec "$@"'
        command = ["unshare", "-rm", "sh", "-c", mount, "sh", str(folder), *command]
    try:
        proc = subprocess.run(command, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    finally:
        os.chmod(folder, 0o755)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    return result["rc"], result["heavy"], proc.stderr.strip()


@pytest.mark.parametrize(
    "argv, message",
    [(["train", "--resume", "RUN"], "cannot write into RUN"),
     (["train", "--run.run_root", "RUN", "--run.name", "new"], "cannot write into RUN"),
     (["plot", "RUN"], "cannot write curves.png"),
     (["eval", "--checkpoint", "RUN", "--episodes", "1"], "cannot write eval_policy_test.json"),
     (["eval", "--policy", "RUN/policy.msgpack"], "give --out a path somewhere writable")],
)  # fmt: skip
def test_a_read_only_run_folder_is_one_line_before_any_work(tmp_path, argv, message):
    """Resuming in it, or evaluating it (the JSON goes beside it), stops before JAX is imported."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (run / "policy.msgpack").write_bytes(b"not decoded: the check comes first")
    argv = [a.replace("RUN", str(run)) for a in argv]
    rc, heavy, err = run_on_a_read_only_folder(run, argv)
    assert (rc, heavy) == (2, []), err
    assert len(err.splitlines()) == 1 and message.replace("RUN", str(run)) in err, err

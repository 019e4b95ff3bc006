"""End-to-end ``haco train`` speed at several learner settings, projected to a 30K-step run.

Each setting is one ``haco train`` process (SafeDriving, simulated human, default paper
hyper-parameters) of ``--steps`` env steps with periodic evaluation, checkpoints, TensorBoard and
the progress bar off, so that only the training loop is timed. Settings run one after another,
repeated ``--rounds`` times in interleaved order, each in a fresh process (compile included).

Reported per setting (medians over rounds):
  * ``steps/s``: env steps per second of the whole run (``summary.json`` ``wall_s``, compile and
    the first ``learning_starts`` update-free steps included);
  * ``steady steps/s``: from the episodes that end after ``--warmup`` steps (``metrics.csv``);
  * ``x ref``: ratio of steps/s to the reference in the same round: the first setting, or with
    ``--reference-tree`` the pre-speed-work code's default (f32, one update per env step);
  * ``30K min``: projected minutes of a 30K-step run: start-up (compile) + 30K / steady rate,
    plus the evaluations a default run does (15 of 10 test episodes and a final one of 50),
    timed here once (:func:`evaluation_seconds`, an upper bound).

    python bench/train_speed.py [--steps 2000] [--rounds 1] [--settings f32:1 f32:10 bf16:10]
        [--reference-tree DIR]   # also time the code before the speed work, as the reference

Writes ``bench/results/train_speed.json`` (every run's numbers and command) and prints a table.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

from report import command_line, write_json

DTYPE_NAMES = {"f32": "float32", "bf16": "bfloat16"}
DEFAULT_SETTINGS = ("f32:1", "f32:10", "bf16:1", "bf16:10", "bf16:25")


def parse_setting(text: str) -> tuple[str, int]:
    """``"bf16:10"`` -> ``("bfloat16", 10)`` (matmul dtype, update block)."""
    try:
        dtype, block = text.split(":")
        return DTYPE_NAMES[dtype], int(block)
    except (ValueError, KeyError):
        raise SystemExit(f"bad setting {text!r}: expected <f32|bf16>:<update_block>, e.g. bf16:10") from None


def run_setting(setting: str, steps: int, seed: int, root: str, warmup: int, tree: str = "") -> dict:
    """One ``haco train`` process; ``tree``: run another checkout's code (``PYTHONPATH``), which
    predates ``matmul_dtype`` (float32 only)."""
    dtype, block = parse_setting(setting)
    name = f"{setting.replace(':', '_b')}_{int(time.time() * 1e3) % 10**8}"
    command = [
        sys.executable,
        "-m",
        "haco_jax.cli",
        "train",
        "--run.name",
        name,
        "--run.run_root",
        root,
        "--run.total_steps",
        str(steps),
        "--run.seed",
        str(seed),
        "--run.eval_every",
        "0",
        "--run.final_eval_episodes",
        "0",
        "--run.checkpoint_every",
        "0",
        "--run.progress",
        "false",
        "--run.tensorboard",
        "false",
        "--haco.update_block",
        str(block),
    ]
    env = dict(os.environ)
    if tree:
        if dtype != "float32":
            raise SystemExit("--reference-tree runs float32 settings only")
        env["PYTHONPATH"] = os.path.abspath(tree) + os.pathsep + env.get("PYTHONPATH", "")
    else:
        command += ["--haco.matmul_dtype", dtype]
    t0 = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env=env, cwd=os.path.abspath(tree) if tree else None)
    process_s = time.perf_counter() - t0
    run_dir = os.path.join(root, name)
    with open(os.path.join(run_dir, "summary.json")) as f:
        summary = json.load(f)
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        episodes = [(int(r["env_steps"]), float(r["wall_s"])) for r in csv.DictReader(f)]
    late = [e for e in episodes if e[0] >= warmup]
    steady = (late[-1][0] - late[0][0]) / (late[-1][1] - late[0][1]) if len(late) >= 2 else float("nan")
    # compile + start-up cost: what the whole run took beyond its steps at the steady rate
    startup_s = summary["wall_s"] - summary["env_steps"] / steady if steady == steady else float("nan")
    label = f"{setting}@ref" if tree else setting
    return {
        "setting": label,
        "tree": tree,
        "matmul_dtype": dtype,
        "update_block": block,
        "command": " ".join(command[2:]),
        "env_steps": summary["env_steps"],
        "updates": summary["updates"],
        "wall_s": summary["wall_s"],
        "process_s": process_s,
        "steps_per_s": summary["env_steps"] / summary["wall_s"],
        "steady_steps_per_s": steady,
        "startup_s": startup_s,
    }


def evaluation_seconds(episodes: int = 10) -> float:
    """Seconds for ``episodes`` test episodes as an evaluation of a competent policy takes them:
    the expert drives (its episodes run to the destination: an upper bound on a learned
    policy's lengths) and the HACO policy is queried on every step as ``evaluate`` does."""
    code = (
        "import time, numpy as np\n"
        "from haco_jax.learners import haco as haco_learner\n"
        "from haco_jax.config import HACOConfig\n"
        "from haco_jax.envs import EnvConfig, make_env\n"
        "from haco_jax.evaluation.rollout import evaluate, haco_policy\n"
        "from haco_jax.human.expert import ExpertDriver\n"
        "env = make_env(EnvConfig(split='test'))\n"
        "state = haco_learner.create(HACOConfig(), env.observation_space.shape[0], env.action_space.shape[0], 0)\n"
        "policy, expert = haco_policy(state), ExpertDriver()\n"
        "def drive(obs):\n"
        "    policy(obs)\n"
        "    return expert.act(env)\n"
        "evaluate(drive, env, 1, on_reset=expert.reset)\n"
        "t = time.perf_counter()\n"
        f"evaluate(drive, env, {episodes}, on_reset=expert.reset)\n"
        "print(time.perf_counter() - t)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return float(out.split()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="env steps per run")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved repeats of every setting")
    parser.add_argument(
        "--settings",
        nargs="+",
        default=list(DEFAULT_SETTINGS),
        help="<f32|bf16>:<update_block>; the first one is the reference",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warmup", type=int, default=500, help="steps excluded from the steady rate")
    parser.add_argument("--total", type=int, default=30_000, help="run length to project to")
    parser.add_argument(
        "--reference-tree",
        default="",
        help="a checkout of the code before the speed work (e.g. `git worktree add /tmp/ref "
        "c1215de`): its f32:1 run becomes the reference setting, as `f32:1@ref`",
    )
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "train_speed.json"))
    args = parser.parse_args(argv)
    for setting in args.settings:
        parse_setting(setting)
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

    runs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="haco_train_speed_") as root:
        jobs = ([("f32:1", args.reference_tree)] if args.reference_tree else []) + [(x, "") for x in args.settings]
        for r in range(args.rounds):
            for setting, tree in jobs:
                run = run_setting(setting, args.steps, args.seed, root, args.warmup, tree)
                run["round"] = r
                runs.append(run)
                print(
                    f"  round {r + 1} {run['setting']:10s} {run['steps_per_s']:6.1f} steps/s "
                    f"(steady {run['steady_steps_per_s']:.1f}, start-up {run['startup_s']:.0f} s)",
                    flush=True,
                )
    eval_10 = evaluation_seconds(10)
    eval_s = 15 * eval_10 + 5 * eval_10  # 15 periodic evaluations of 10 episodes + a final one of 50

    labels = [run_label for run_label in dict.fromkeys(x["setting"] for x in runs)]
    reference = labels[0]
    rows = []
    for setting in labels:
        mine = [x for x in runs if x["setting"] == setting]
        ratios = [
            x["steps_per_s"]
            / next(y for y in runs if y["setting"] == reference and y["round"] == x["round"])["steps_per_s"]
            for x in mine
        ]
        steady = statistics.median(x["steady_steps_per_s"] for x in mine)
        startup = statistics.median(x["startup_s"] for x in mine)
        rows.append(
            {
                "setting": setting,
                "matmul_dtype": mine[0]["matmul_dtype"],
                "update_block": mine[0]["update_block"],
                "steps_per_s": statistics.median(x["steps_per_s"] for x in mine),
                "steady_steps_per_s": steady,
                "ratio_to_reference": statistics.median(ratios),
                "projected_minutes": (startup + args.total / steady + eval_s) / 60.0,
                "projected_minutes_without_eval": (startup + args.total / steady) / 60.0,
            }
        )

    minutes = f"{args.total // 1000}K min"
    header = f"{'setting':10s} {'steps/s':>8s} {'steady':>7s} {'x ref':>6s} {minutes:>8s} {'(no eval)':>9s}"
    print(
        f"\n{args.steps} env steps per run, medians over {args.rounds} round(s); reference {reference}\n"
        f"{header}\n" + "-" * len(header)
    )
    for r in rows:
        print(
            f"{r['setting']:10s} {r['steps_per_s']:8.1f} {r['steady_steps_per_s']:7.1f} {r['ratio_to_reference']:6.2f} "
            f"{r['projected_minutes']:8.1f} {r['projected_minutes_without_eval']:9.1f}"
        )
    print(f"evaluation: {eval_10:.1f} s per 10 test episodes -> {eval_s / 60:.1f} min per {args.total // 1000}K run")

    result = {
        "command": command_line(__file__, argv),
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count()},
        "steps": args.steps,
        "rounds": args.rounds,
        "reference": reference,
        "eval_seconds_per_10_episodes": eval_10,
        "rows": rows,
        "runs": runs,
    }
    write_json(args.out, result)


if __name__ == "__main__":
    main()

"""``haco`` command line: ``train``, ``eval``, ``drive``, ``plot``.

``haco eval --checkpoint RUN_OR_STEP`` evaluates a checkpoint of a ``haco train`` run; ``haco eval
--policy FILE`` a committed policy (``<run>/policy.msgpack``, written by every training run: HACO,
SAC-RS, BC). Both run the deterministic policy without the guardian on ``--split`` (test) or
``--scene-seeds``, with the run's env settings (``--env.<field>`` flags override them).

Every config field is a flag named ``--<section>.<field>`` with section ``haco`` (learner),
``env``, ``gate`` or ``run``, e.g. ``haco train --run.total_steps 2000 --haco.batch_size 256
--gate.style rare-long``. Tuples take comma-separated values (``--haco.hidden_sizes 64,64``),
booleans ``true/false``, optional fields ``none``. A bad flag or value prints one error line.
``haco <command> --help`` gives each flag a line from its config class's docstring, its allowed
values and its default.

``haco drive`` opens a window, so it needs a display: without one it stops with an error line.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import os
import re
import sys
import textwrap
from typing import Any, Mapping, Optional, Sequence

SECTIONS = ("haco", "env", "gate", "run")


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors raise :class:`CLIError` (one line, no usage dump)."""

    def error(self, message):
        raise CLIError(message)


def _section_classes():
    from haco_jax.config import HACOConfig, RunConfig
    from haco_jax.envs.env_config import EnvConfig
    from haco_jax.human.gate_config import GateConfig

    return {"haco": HACOConfig, "env": EnvConfig, "gate": GateConfig, "run": RunConfig}


# ------------------------------------------------------------------------- help from docstrings
_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :class:`x.Y` -> Y (the last dotted part)
_LITERAL = re.compile(r"``([^`]+)``")
_STRONG = re.compile(r"\*\*(\S(?:[^*]*\S)?)\*\*")
_EMPHASIS = re.compile(r"(?<![\w*])\*(\S(?:[^*]*\S)?)\*(?![\w*])")
_ENTRY = re.compile(r"^(\s+)([A-Za-z_]\w*(?:\s*[,/]\s*[A-Za-z_]\w*)*)\s*:\s+(\S.*)$")


def plain_text(text: str) -> str:
    """``text`` with reST markup rendered as plain text: ````x```` -> ``x``, ``:class:`a.B``` ->
    ``B``, ``**x**`` / ``*x*`` -> ``x``."""
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text)
    text = _LITERAL.sub(r"\1", text)
    return _EMPHASIS.sub(r"\1", _STRONG.sub(r"\1", text))


def first_sentence(text: str) -> str:
    """The first sentence of ``text``: up to the first ``.``, ``!`` or ``?`` that is outside
    brackets and followed by a space and a capital letter, a digit, a bracket or a quote (so ``e.g. a``,
    ``2.0`` and ``(... ). Then`` are handled)."""
    text = " ".join(text.split())
    depth = 0
    for i, ch in enumerate(text):
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth = max(depth - 1, 0)
        elif ch in ".!?" and depth == 0 and text[i + 1:i + 2] == " " and i + 2 < len(text) \
                and (text[i + 2].isupper() or text[i + 2].isdigit() or text[i + 2] in "(`'\"*"):
            return text[:i + 1]
    return text


def _docstring_entries(doc: str, names: set) -> dict[str, str]:
    """``{field: description}`` from the Google-style entries (``name: text``, ``a, b: text`` or
    ``a / b: text``, continued on more-indented lines) of any section of ``doc`` whose names are
    all in ``names``."""
    out: dict[str, str] = {}
    current: Optional[tuple[list, int, list]] = None

    def flush():
        if current is not None:
            for name in current[0]:
                out.setdefault(name, " ".join(current[2]))

    for line in inspect.cleandoc(doc).splitlines():
        indent = len(line) - len(line.lstrip())
        m = _ENTRY.match(line)
        fields = [n.strip() for n in re.split(r"[,/]", m.group(2))] if m else []
        if m and all(f in names for f in fields):
            flush()
            current = (fields, indent, [m.group(3).strip()])
        elif current is not None and line.strip() and indent > current[1]:
            current[2].append(line.strip())
        else:
            flush()
            current = None
    flush()
    return out


def _attribute_docstrings(cls: type) -> dict[str, str]:
    """``{field: docstring}`` of the string literals that follow field declarations in the body
    of ``cls`` (the style of :class:`~haco_jax.envs.env_config.EnvConfig`)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            out[node.target.id] = after.value.value
    return out


@functools.lru_cache(maxsize=None)
def field_descriptions(cls: type) -> dict[str, str]:
    """``{field: one-line description}`` of config dataclass ``cls``: the first sentence of its
    docstring entry (class docstring sections such as ``Attributes:``, or a string literal after
    the field), as plain text. Fields without one are missing from the dict."""
    names = {f.name for f in dataclasses.fields(cls)}
    docs = _attribute_docstrings(cls)
    for klass in cls.__mro__:  # a field documented by a base class counts too
        for name, text in _docstring_entries(klass.__doc__ or "", names).items():
            docs.setdefault(name, text)
    out = {}
    for name, text in docs.items():
        line = first_sentence(plain_text(text))
        if line:
            out[name] = line[0].upper() + line[1:]
    return out


def _flag_text(value: Any) -> str:
    """``value`` as it is written on the command line."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(_flag_text(v) for v in value)
    return str(value)


def field_help(cls: type, f: dataclasses.Field, show_default: bool = True) -> str:
    """The help line of the flag of field ``f`` of ``cls``: its description and (``show_default``)
    its default. (The allowed values of a choice field are the flag's metavar, ``{a,b}``.)"""
    text = field_descriptions(cls).get(f.name, "")
    if show_default:
        default = f.default if f.default is not dataclasses.MISSING else None
        text = f"{text} (default: {_flag_text(default)})".strip()
    return text.replace("%", "%%")


def _metavar(cls: type, f: dataclasses.Field) -> str:
    from haco_jax.validation import field_choices

    choices = field_choices(cls).get(f.name)
    if choices:
        return "{" + ",".join(map(str, choices)) + "}"
    return _type_metavar(str(f.type).replace("typing.", "").replace(" ", ""))


def _type_metavar(t: str) -> str:
    """``Optional[float]`` -> ``FLOAT|none``, ``tuple[int,...]`` -> ``INT,...``, ``bool`` ->
    ``{true,false}``."""
    if t.startswith("Optional[") and t.endswith("]"):
        return _type_metavar(t[len("Optional["):-1]) + "|none"
    if t.endswith("|None"):
        return _type_metavar(t[:-len("|None")]) + "|none"
    if t.startswith("tuple[") and t.endswith("]"):
        return ",".join("..." if p == "..." else _type_metavar(p) for p in t[len("tuple["):-1].split(","))
    return {"bool": "{true,false}", "str": "TEXT"}.get(t, t.upper())


# ------------------------------------------------------------------------------------ flags
def parse_flag_value(text: str, type_name: str, default: Any, flag: str):
    """The value of flag ``flag`` given as ``text``, for a field of type ``type_name`` (its
    annotation string) whose current value is ``default``: ``true/false`` for bools,
    comma-separated tuples, ``none`` for optional fields; :class:`CLIError` if it does not
    parse."""
    t = type_name.replace("typing.", "").replace(" ", "")
    optional = t.startswith("Optional[") or t.endswith("|None") or t.startswith("None|")
    if optional and text.lower() in ("none", "null", ""):
        return None
    base = t[len("Optional["):-1] if t.startswith("Optional[") else t.replace("|None", "").replace("None|", "")
    if isinstance(default, bool) or base == "bool":
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise CLIError(f"{flag}: expected true/false, got {text!r}")
    if base.startswith("tuple") or isinstance(default, tuple):
        inner = base[len("tuple["):].split(",")[0].rstrip("]") if base.startswith("tuple[") else (
            type(default[0]).__name__ if default else "float")
        parts = [p for p in text.split(",") if p.strip() != ""]
        return tuple(parse_flag_value(p.strip(), inner, None, flag) for p in parts)
    try:
        if base == "int" or isinstance(default, int):
            return int(text)
        if base == "float" or isinstance(default, float):
            return float(text)
    except ValueError:
        raise CLIError(f"{flag}: expected a {base}, got {text!r}") from None
    return text


_parse_scalar = parse_flag_value  # removed when sac_loop goes (it imports this name)


def add_config_flags(parser: argparse.ArgumentParser, sections: Optional[Mapping[str, type]] = None,
                     show_defaults: bool = True, titles: Optional[Mapping[str, str]] = None) -> None:
    """One ``--<section>.<field>`` flag per field of each config class in ``sections``
    (``{section: dataclass}``; default: ``haco``, ``env``, ``gate``, ``run``), in one argument
    group per section (title ``titles[section]`` if given). Each flag's help is the field's
    description (:func:`field_descriptions`), its allowed values and (``show_defaults``) its
    default; a flag not given stays ``None`` (keep the config's value)."""
    sections = _section_classes() if sections is None else sections
    for section, cls in sections.items():
        title = (titles or {}).get(section, f"{section} config ({cls.__name__})")
        group = parser.add_argument_group(title)
        for f in dataclasses.fields(cls):
            group.add_argument(f"--{section}.{f.name}", dest=f"{section}.{f.name}", default=None,
                               metavar=_metavar(cls, f), help=field_help(cls, f, show_defaults))


def section_changes(args: argparse.Namespace, section: str, cls: type, base: Any = None) -> dict:
    """``{field: value}`` of the ``--<section>.<field>`` flags given in ``args`` (parsed against
    the values of ``base``, an instance of ``cls``, or the class defaults)."""
    changes = {}
    for f in dataclasses.fields(cls):
        text = getattr(args, f"{section}.{f.name}", None)
        if text is None:
            continue
        current = getattr(base, f.name) if base is not None else (
            f.default if f.default is not dataclasses.MISSING else None)
        changes[f.name] = parse_flag_value(text, str(f.type), current, f"--{section}.{f.name}")
    return changes


def config_from_flags(args: argparse.Namespace, section: str, cls: type, base: Any = None):
    """An instance of ``cls``: ``base`` (default ``cls()``) with the ``--<section>.<field>`` flags
    of ``args`` applied; :class:`CLIError` (one line) if a value is invalid."""
    changes = section_changes(args, section, cls, base)
    try:
        return dataclasses.replace(base, **changes) if base is not None else cls(**changes)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def config_from_args(args: argparse.Namespace, base=None):
    """Apply the ``--section.field`` flags given on the command line to ``base`` (or defaults)."""
    from haco_jax.config import ExperimentConfig

    base = base or ExperimentConfig()
    classes = _section_classes()
    changes = {s: section_changes(args, s, cls, getattr(base, s)) for s, cls in classes.items()}
    try:
        sections = {s: dataclasses.replace(getattr(base, s), **changes[s]) for s in classes}
        return dataclasses.replace(base, **sections)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def _load_run_config(run_dir: str):
    from haco_jax.config import ExperimentConfig

    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise CLIError(f"{run_dir} has no config.json: not a run folder")
    with open(path) as f:
        return ExperimentConfig.from_dict(json.load(f))


# ---------------------------------------------------------------------------------- commands
def missing_display() -> Optional[str]:
    """Why no window can be shown here (``None`` when one can): ``SDL_VIDEODRIVER`` is
    ``offscreen`` / ``dummy``, or, on Linux with no video driver chosen, neither ``DISPLAY`` nor
    ``WAYLAND_DISPLAY`` is set."""
    driver = os.environ.get("SDL_VIDEODRIVER", "")
    if driver.lower() in ("offscreen", "dummy"):
        return f"SDL_VIDEODRIVER={driver} shows no window"
    if not driver and sys.platform.startswith("linux") \
            and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        return "neither DISPLAY nor WAYLAND_DISPLAY is set"
    return None


def cmd_train(args, realtime_device: Optional[str] = None) -> int:
    from haco_jax.loop import Trainer

    if args.resume:
        run_dir = os.path.abspath(args.resume)
        config = config_from_args(args, _load_run_config(run_dir))
    else:
        config = config_from_args(args)
        run_dir = None
    if realtime_device:
        config = dataclasses.replace(
            config,
            gate=dataclasses.replace(config.gate, kind=realtime_device),
            run=dataclasses.replace(config.run, realtime=True, render=True),
        )
    window = None
    if realtime_device:  # the window names the project and the run (not highway-env's default)
        from haco_jax.human.display import DrivingWindow

        window = DrivingWindow(title=f"haco-jax: {config.run.name}")
    try:
        trainer = Trainer(config, run_dir=run_dir, resume=bool(args.resume), window=window)
    except (FileExistsError, FileNotFoundError) as err:
        if window is not None:
            window.close()
        raise CLIError(str(err)) from None
    print(f"run folder: {trainer.run_dir}", flush=True)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    print(json.dumps({k: v for k, v in summary.items() if k != "run_dir"}, indent=2))
    if summary["interrupted"]:
        print(f"interrupted: continue with  haco train --resume {trainer.run_dir}")
    return 0


def _checkpoint_location(path: str) -> tuple[str, Optional[int]]:
    """``(run_dir, step)`` for a run folder, its checkpoints folder or one checkpoint step."""
    path = os.path.abspath(path)
    if os.path.exists(os.path.join(path, "config.json")):
        return path, None
    if os.path.basename(path) == "checkpoints":
        return os.path.dirname(path), None
    parent = os.path.dirname(path)
    if os.path.basename(parent) == "checkpoints" and os.path.basename(path).isdigit():
        return os.path.dirname(parent), int(os.path.basename(path))
    raise CLIError(f"{path} is neither a run folder nor a checkpoint under <run>/checkpoints/")


EVAL_PRINT_KEYS = ("success_rate", "safe_success_rate", "mean_cost", "collisions_per_episode",
                   "mean_return", "route_completion", "episodes")


def _eval_env_config(args, env_config):
    """The env settings of an evaluation: ``env_config`` with ``--env.*`` flags, the split and
    any ``--scene-seeds`` applied."""
    from haco_jax.config import ExperimentConfig
    from haco_jax.envs.env_config import EnvConfig

    env_config = env_config if env_config is not None else EnvConfig()
    env_config = config_from_args(args, ExperimentConfig(env=env_config)).env
    changes: dict[str, Any] = {"split": args.split}
    if args.scene_seeds is not None:
        changes["scene_seeds"] = args.scene_seeds
    try:
        return dataclasses.replace(env_config, **changes)
    except (ValueError, TypeError) as err:
        raise CLIError(str(err)) from None


def _run_eval(args, state, env, extra: dict, default_out: str) -> int:
    """Evaluate the deterministic policy of ``state`` on ``env``; write and print the metrics."""
    from haco_jax.evaluate import evaluate, haco_policy

    episodes = args.episodes if args.episodes is not None else (
        len(args.scene_seeds) if args.scene_seeds is not None else 50)
    obs_dim, act_dim = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    if (state.obs_dim, state.act_dim) != (obs_dim, act_dim):
        raise CLIError(f"the policy takes {state.obs_dim} observations and gives {state.act_dim} actions "
                       f"but this env has {obs_dim} and {act_dim} (set the env flags it was trained with, "
                       f"e.g. --env.lidar_beams)")
    env_config = env.unwrapped.env_config
    result = evaluate(haco_policy(state), env, episodes)
    result.update({"split": args.split, "scene_seeds": list(env_config.seeds),
                   "crash_terminates": env_config.crash_terminates, **extra})
    out = args.out or default_out
    with open(out, "w") as f:
        json.dump(result, f, indent=2)
    print(json.dumps({k: result[k] for k in EVAL_PRINT_KEYS}, indent=2))
    print(f"wrote {out}")
    return 0


def _eval_tag(args) -> str:
    return args.split if args.scene_seeds is None else "seeds"


def cmd_eval(args) -> int:
    if args.policy is not None:
        return cmd_eval_policy(args)
    from haco_jax import train_state as ts
    from haco_jax.checkpoint import Checkpointer
    from haco_jax.envs import make_env

    run_dir, step = _checkpoint_location(args.checkpoint)
    config = _load_run_config(run_dir)
    env = make_env(_eval_env_config(args, config.env))
    template = ts.create(config.haco, int(env.observation_space.shape[0]), int(env.action_space.shape[0]), seed=0)
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
    try:
        try:
            state, counters = ckpt.restore(template, step)
        except FileNotFoundError as err:
            raise CLIError(str(err)) from None
        step = ckpt.latest_step() if step is None else step
        return _run_eval(args, state, env, {"checkpoint_step": step, "run_dir": run_dir},
                         os.path.join(run_dir, f"eval_step{step}_{_eval_tag(args)}.json"))
    finally:
        ckpt.close()
        env.close()


def cmd_eval_policy(args) -> int:
    """``haco eval --policy FILE``: a committed policy (:mod:`haco_jax.policy_file`)."""
    from haco_jax.envs import make_env
    from haco_jax.envs.env_config import EnvConfig
    from haco_jax.policy_file import PolicyFileError, load_policy

    try:
        policy = load_policy(args.policy)
    except PolicyFileError as err:
        raise CLIError(str(err)) from None
    stored = policy.meta.get("env")
    env_config = None
    if isinstance(stored, dict):
        known = {f.name for f in dataclasses.fields(EnvConfig)}
        try:
            env_config = EnvConfig(**{k: v for k, v in stored.items() if k in known})
        except (ValueError, TypeError) as err:
            raise CLIError(f"{args.policy}: its env settings are invalid: {err}") from None
    env = make_env(_eval_env_config(args, env_config))
    path = os.path.abspath(args.policy)
    stem = os.path.splitext(os.path.basename(path))[0]
    try:
        return _run_eval(args, policy, env, {"policy": path, "method": policy.meta.get("method")},
                         os.path.join(os.path.dirname(path), f"eval_{stem}_{_eval_tag(args)}.json"))
    finally:
        env.close()


def _scene_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative scene seeds, got {text!r}")
    return seeds


def cmd_plot(args) -> int:
    from haco_jax.plotting import plot_run

    try:
        print(plot_run(args.run_dir))
    except FileNotFoundError as err:
        raise CLIError(str(err)) from None
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="haco", description=plain_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", parser_class=Parser)

    def command(name: str, summary: str, usage: Optional[str] = None) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=summary, description=summary[0].upper() + summary[1:] + ".",
                              usage=usage)

    train = command("train", "train HACO with the simulated human (paper's main experiment by default)",
                    "haco train [-h] [--resume RUN_DIR] [--<section>.<field> VALUE ...]")
    train.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run")
    add_config_flags(train)
    drive = command("drive", "a person copilots in real time (keyboard or joystick)",
                    "haco drive [-h] [--device {keyboard,joystick}] [--resume RUN_DIR] [--<section>.<field> VALUE ...]")
    drive.add_argument("--device", choices=("keyboard", "joystick"), default="keyboard",
                       help="what the person drives with (default: keyboard; needs a display)")
    drive.add_argument("--resume", metavar="RUN_DIR", help="continue an earlier session")
    add_config_flags(drive)
    ev = command("eval", "evaluate a checkpoint or a policy file on test scenes without the guardian",
                 "haco eval [-h] (--checkpoint RUN_OR_STEP | --policy FILE) [--episodes N] [--split {train,test}]\n"
                 "                 [--scene-seeds S1,S2,...] [--out OUT] [--env.<field> VALUE ...]")
    what = ev.add_mutually_exclusive_group(required=True)
    what.add_argument("--checkpoint", metavar="RUN_OR_STEP",
                      help="run folder or <run>/checkpoints/<step> (haco train runs)")
    what.add_argument("--policy", metavar="FILE", help="a policy file (<run>/policy.msgpack of any training run)")
    ev.add_argument("--episodes", type=int, default=None, metavar="N",
                    help="episodes (default: 50, or one per --scene-seeds seed); episode k drives scene k mod n")
    ev.add_argument("--split", choices=("train", "test"), default="test",
                    help="the 50 scenes to evaluate on (default: test)")
    ev.add_argument("--scene-seeds", type=_scene_seeds, metavar="S1,S2,...",
                    help="explicit scene seeds instead of the split's 50")
    ev.add_argument("--out", help="metrics JSON path (default: beside the checkpoint's run / the policy file)")
    add_config_flags(ev, {"env": _section_classes()["env"]}, show_defaults=False,
                     titles={"env": "env config (EnvConfig; default: the run's settings)"})
    plot = command("plot", "write curves.png of a run")
    plot.add_argument("run_dir", help="a run folder (with metrics.csv)")
    return parser


def configure_dispatch() -> None:
    """Run XLA:CPU computations inline (synchronous dispatch) unless the user set
    ``JAX_CPU_ENABLE_ASYNC_DISPATCH``; call before the first JAX computation.

    Measured (``bench/update_throughput.py``, ``bench/train_speed.py``): ``act`` on one
    observation takes 25-36 us inline against 52-107 us with async dispatch (a thread hand-off per
    call), and ``haco train`` runs at the same env steps/s either way (42.6 vs 41.9, interleaved
    2K-step runs). With async dispatch (and on GPUs) the loop's next-block sampling overlaps the
    running update block; inline, it follows it.
    """
    if "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ:
        import jax

        jax.config.update("jax_cpu_enable_async_dispatch", False)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        if args.command == "drive":
            reason = missing_display()
            if reason is not None:
                raise CLIError(f"haco drive needs a display for its window, and {reason} "
                               "(run it in a desktop session; haco train drives with the simulated human)")
        configure_dispatch()
        if args.command == "train":
            return cmd_train(args)
        if args.command == "drive":
            return cmd_train(args, realtime_device=args.device)
        if args.command == "eval":
            if args.episodes is not None and args.episodes < 1:
                raise CLIError("--episodes must be >= 1")
            return cmd_eval(args)
        if args.command == "plot":
            return cmd_plot(args)
    except CLIError as err:
        print(f"haco: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The command line's help, its flag builder, ``haco drive`` without a display, env registration."""

import dataclasses
import os
import subprocess
import sys

import pytest

from haco_jax.cli import commands as cli
from haco_jax.config import BCConfig, HACOConfig, ILConfig, RunConfig, SACConfig, flag_help, flags
from haco_jax.config.env import EnvConfig
from haco_jax.config.gate import GateConfig
from haco_jax.config.validation import field_choices

CONFIG_CLASSES = (HACOConfig, SACConfig, BCConfig, ILConfig, RunConfig, EnvConfig, GateConfig)
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("cls", CONFIG_CLASSES, ids=lambda c: c.__name__)
def test_every_config_field_has_a_one_line_description(cls):
    descriptions = flag_help.field_descriptions(cls)
    for f in dataclasses.fields(cls):
        text = descriptions.get(f.name, "")
        assert text.strip(), f"{cls.__name__}.{f.name} has no docstring entry"
        assert "\n" not in text and "``" not in text and ":class:" not in text, text
        help_line = flag_help.field_help(cls, f)
        assert help_line.startswith(text) and "(default: " in help_line


def test_docstring_entries_with_several_names_continuations_and_markup():
    class Doc:
        """Something.

        Attributes:
            a, b: shared text
                continued here. Second sentence.
            c / d: with ``literal`` and :class:`~pkg.mod.Thing`, e.g. a **bold** 2.0 value. More.
            e: ``"x"`` | ``"y"`` (the first; see :data:`CHOICES`). Rest.
            not_a_field: ignored.

        Some prose: not an entry.
        """

    entries = flag_help._docstring_entries(Doc.__doc__, {"a", "b", "c", "d", "e"})
    assert entries["a"] == entries["b"] == "shared text continued here. Second sentence."
    assert (
        flag_help.first_sentence(flag_help.plain_text(entries["c"])) == "with literal and Thing, e.g. a bold 2.0 value."
    )
    assert flag_help.first_sentence(flag_help.plain_text(entries["e"])) == '"x" | "y" (the first; see CHOICES).'
    assert set(entries) == {"a", "b", "c", "d", "e"}
    # The shapes used by the real configs.
    assert flag_help.field_descriptions(HACOConfig)["critic_lr"] == "Adam learning rates."
    assert flag_help.field_descriptions(HACOConfig)["cost_fn"].startswith('Intervention cost, "cosine" = 1 - cos(')
    assert flag_help.field_descriptions(GateConfig)["joy_invert_brake"] == "Negate the raw axis value."
    assert flag_help.field_descriptions(EnvConfig)["lidar_range"] == "Lidar range [m]."


def test_choice_fields_list_exactly_what_the_validators_accept():
    for cls in CONFIG_CLASSES:
        for name, choices in field_choices(cls).items():
            field = next(f for f in dataclasses.fields(cls) if f.name == name)
            assert field.default in choices
            with pytest.raises(ValueError) as err:
                cls(**{name: "not-a-choice"})
            assert name in str(err.value)
            for value in choices:
                assert str(value) in str(err.value)
    assert field_choices(HACOConfig)["cost_fn"] == ("cosine", "constant")
    assert field_choices(EnvConfig) == {
        "split": ("train", "test"),
        "observation": ("v1", "v2"),
        "vehicle": ("v1", "v2"),
    }


def _help(argv, capsys) -> str:
    if argv:
        with pytest.raises(SystemExit):
            cli.main(argv)
    else:
        assert cli.main([]) == 2  # no command: the top-level help
    return capsys.readouterr().out


def test_help_shows_descriptions_choices_and_defaults_without_rst(capsys):
    for argv in ([], ["--help"], ["train", "--help"], ["eval", "--help"], ["drive", "--help"]):
        out = _help(argv, capsys)
        assert "usage: haco" in out and "``" not in out and ":class:" not in out and ":mod:" not in out, argv
    out = _help(["train", "--help"], capsys)
    assert "--haco.cost_fn {cosine,constant}" in out
    assert "(default: cosine)" in out and "Discount factor. (default: 0.99)" in out
    assert "--gate.style {frequent-short,rare-long}" in out and "--run.render {true,false}" in out
    assert "--haco.hidden_sizes INT,..." in out and "(default: 256,256)" in out
    assert len(out.splitlines()[0]) < 100  # a short usage line, not every flag


def test_parse_flag_value():
    assert flags.parse_flag_value("64,64", "tuple[int, ...]", (256, 256), "--x") == (64, 64)
    assert flags.parse_flag_value("none", "Optional[float]", 10.0, "--x") is None
    assert flags.parse_flag_value("off", "bool", True, "--x") is False
    with pytest.raises(flags.CLIError, match="--x: expected a float"):
        flags.parse_flag_value("abc", "float", 1.0, "--x")


def test_add_config_flags_takes_any_sections():
    parser = flags.Parser(prog="p")
    flags.add_config_flags(parser, {"bc": BCConfig})
    args = parser.parse_args(["--bc.update_block", "20", "--bc.hidden_sizes", "8", "--bc.loss", "mse"])
    config = flags.config_from_flags(args, "bc", BCConfig)
    assert (config.update_block, config.hidden_sizes, config.loss) == (20, (8,), "mse")
    assert flags.config_from_flags(parser.parse_args([]), "bc", BCConfig) == BCConfig()
    with pytest.raises(flags.CLIError, match="BCConfig.loss='l1' is invalid: expected one of"):
        flags.config_from_flags(parser.parse_args(["--bc.loss", "l1"]), "bc", BCConfig)


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--bc.demos", "d.npz", "--bc.batch_size", "0"], "batch_size"),
        (["--bc.demos", "d.npz", "--bc.loss", "l1"], "loss"),
        (["--bc.demos", "d.npz", "--batch-size", "8"], "unrecognized"),
        ([], "--bc.demos"),
        (["--bc.demos", "/nonexistent/d.npz"], "not found"),
    ],
)
def test_bc_train_errors_are_one_line(argv, message, capsys, tmp_path):
    argv = ["train", "--method", "bc", "--run.run_root", str(tmp_path), *argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err


def test_train_help_lists_the_bc_flags(capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    out = capsys.readouterr().out
    assert "--bc.loss {mle,mse}" in out and "Adam learning rate. (default: 0.0001)" in out


def _message(cls, **kwargs) -> str:
    with pytest.raises(ValueError) as err:
        cls(**kwargs)
    return str(err.value)


def test_validation_messages_are_unchanged():
    assert _message(HACOConfig, gamma=1.5) == "HACOConfig.gamma=1.5 is invalid: expected a number in [0.0, 1.0)"
    assert (
        _message(HACOConfig, cost_fn="x") == "HACOConfig.cost_fn='x' is invalid: expected one of ('cosine', 'constant')"
    )
    assert _message(BCConfig, loss="l1") == "BCConfig.loss='l1' is invalid: expected one of ('mle', 'mse')"
    assert _message(EnvConfig, split="val") == "EnvConfig.split must be 'train' or 'test'; got 'val'"
    assert (
        _message(EnvConfig, lanes_range=(3, 2))
        == "EnvConfig.lanes_range must be a (min, max) tuple with 1 <= min <= max <= 6; got (3, 2)"
    )
    assert (
        _message(GateConfig, min_takeover_steps=0)
        == "GateConfig.min_takeover_steps=0 is invalid: expected an int >= 1 or None"
    )
    assert _message(GateConfig, kb_brake=0.5) == "GateConfig.kb_brake=0.5 is invalid: expected a number in [-1.0, 0.0]"
    assert (
        _message(GateConfig, kind="wheel")
        == "GateConfig.kind='wheel' is invalid: expected one of ('simulated', 'keyboard', 'joystick', 'none')"
    )
    assert GateConfig(deviation_threshold=float("inf")).deviation_threshold == float("inf")  # as before
    assert "grad_clip_norm" in _message(HACOConfig, grad_clip_norm=float("inf"))


@pytest.mark.parametrize(
    "env",
    [
        {"SDL_VIDEODRIVER": "offscreen"},
        {"SDL_VIDEODRIVER": "dummy", "DISPLAY": ":0"},
        {"SDL_VIDEODRIVER": None, "DISPLAY": None, "WAYLAND_DISPLAY": None},
    ],
)
def test_drive_without_a_display_stops_with_one_line(env, monkeypatch, capsys):
    monkeypatch.setattr(sys, "platform", "linux")
    for key, value in env.items():
        if value is None:
            monkeypatch.delenv(key, raising=False)
        else:
            monkeypatch.setenv(key, value)
    assert cli.main(["drive", "--run.total_steps", "10"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs a display" in err and "Traceback" not in err


def test_missing_display_accepts_a_desktop_session(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setenv("WAYLAND_DISPLAY", "wayland-0")
    assert cli.missing_display() is None
    monkeypatch.delenv("WAYLAND_DISPLAY")
    monkeypatch.setenv("DISPLAY", ":0")
    assert cli.missing_display() is None
    monkeypatch.setattr(sys, "platform", "darwin")
    monkeypatch.delenv("DISPLAY")
    assert cli.missing_display() is None


def test_the_driving_window_keeps_its_caption_after_the_env_renders(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "offscreen")
    import pygame

    from haco_jax.envs import make_env
    from haco_jax.human.display import DrivingWindow

    window = DrivingWindow(title="haco-jax: test-run")
    env = make_env(EnvConfig(lanes_range=(3, 3)), render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()  # highway-env's viewer sets the caption "Highway-env"
        window.render(frame)
        assert pygame.display.get_caption()[0] == "haco-jax: test-run"
    finally:
        env.close()
        window.close()


def test_import_haco_jax_registers_the_env():
    code = (
        "import sys, haco_jax, gymnasium as gym\n"
        "assert 'highway_env' not in sys.modules and 'jax' not in sys.modules\n"
        "env = gym.make('haco/SafeDriving-v0', split='test')\n"
        "assert env.unwrapped.env_config.split == 'test'\n"
        "env.close()\n"
    )
    env = {**os.environ, "SDL_VIDEODRIVER": "offscreen", "SDL_AUDIODRIVER": "dummy", "JAX_PLATFORMS": "cpu"}
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr

"""Gate protocol: the first-step rule, episode boundaries, cost functions, ScriptedGate, config."""

import dataclasses

import numpy as np
import pytest

from haco_jax.config.presets import PRESETS_BY_JUDGE
from haco_jax.human import STYLE_PRESETS, GateConfig, GateDecision, ScriptedGate
from haco_jax.human.costs import cosine_cost

A_N = np.array([0.5, 0.5], np.float32)
A_H = np.array([1.0, 0.0], np.float32)


def run(gate, n, reset_at=()):
    out = []
    gate.reset(None)
    for t in range(n):
        if t in reset_at:
            gate.reset(None)
        out.append(gate.step(None, A_N, None))
    return out


def test_decision_types():
    d = ScriptedGate([0], human_action=A_H).step(None, A_N)
    assert isinstance(d, GateDecision)
    assert d.human_action.dtype == np.float32 and d.human_action.shape == (2,)
    assert isinstance(d.cost, float) and isinstance(d.takeover, bool)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.cost = 3.0


def test_first_step_rule_cost_only_at_takeover_start():
    gate = ScriptedGate({2, 3, 4, 7}, human_action=A_H)
    ds = run(gate, 9)
    takeover = [d.takeover for d in ds]
    assert takeover == [False, False, True, True, True, False, False, True, False]
    starts = [d.takeover_start for d in ds]
    assert starts == [False, False, True, False, False, False, False, True, False]
    expected = cosine_cost(A_N, A_H)
    assert expected == pytest.approx(1 - np.sqrt(0.5))
    costs = [d.cost for d in ds]
    assert costs == pytest.approx([0, 0, expected, 0, 0, 0, 0, expected, 0])
    assert gate.total_cost == pytest.approx(2 * expected)
    assert gate.total_takeover_steps == 4 and gate.total_takeover_starts == 2
    assert gate.takeover_rate == pytest.approx(4 / 9)


def test_takeover_on_episode_first_step_is_a_start():
    gate = ScriptedGate({0, 1}, human_action=A_H, per_episode=True)
    gate.reset(None)
    d0 = gate.step(None, A_N)
    d1 = gate.step(None, A_N)
    assert d0.takeover_start and d0.cost > 0
    assert not d1.takeover_start and d1.cost == 0.0


def test_takeover_spanning_episode_end_restarts_cost():
    # global steps 0..5 all takeover; an episode boundary before step 3
    gate = ScriptedGate(lambda t: True, human_action=A_H)
    ds = run(gate, 6, reset_at={3})
    assert [d.takeover_start for d in ds] == [True, False, False, True, False, False]
    assert [d.cost > 0 for d in ds] == [True, False, False, True, False, False]
    assert gate.episodes == 2 and gate.episode_steps == 3
    assert gate.episode_cost == pytest.approx(cosine_cost(A_N, A_H))


def test_constant_vs_cosine():
    same = lambda obs, a, t: a  # the human agrees with the agent
    cos_gate = ScriptedGate({0}, human_action=same, cost_fn="cosine")
    const_gate = ScriptedGate({0}, human_action=same, cost_fn="constant")
    assert cos_gate.step(None, A_N).cost == pytest.approx(0.0, abs=1e-7)
    assert const_gate.step(None, A_N).cost == 1.0
    opp = ScriptedGate({0}, human_action=-A_N, cost_fn="cosine")
    assert opp.step(None, A_N).cost == pytest.approx(2.0)


def test_custom_cost_callable_and_clipping():
    seen = []

    def cost(a_n, a_h):
        seen.append((a_n.copy(), a_h.copy()))
        return 0.25

    gate = ScriptedGate([0], human_action=[3.0, -3.0], cost_fn=cost)
    d = gate.step(None, [2.0, 0.0])
    assert d.cost == 0.25
    np.testing.assert_array_equal(d.human_action, [1.0, -1.0])
    np.testing.assert_array_equal(seen[0][0], [1.0, 0.0])


def test_scripted_callable_schedule_and_action_fn():
    gate = ScriptedGate(lambda t: t % 2 == 1, human_action=lambda obs, a, t: [0.0, t / 10])
    ds = [gate.step(None, A_N) for _ in range(4)]
    assert [d.takeover for d in ds] == [False, True, False, True]
    assert ds[3].human_action[1] == pytest.approx(0.3)
    assert ds[3].info["t"] == 3


def test_bad_action_shape_raises():
    with pytest.raises(ValueError):
        ScriptedGate([0]).step(None, np.zeros(3))


def test_gate_config_validation_names_field():
    for kw, field in [
        (dict(kind="wheel"), "kind"),
        (dict(style="sometimes"), "style"),
        (dict(miss_probability=1.5), "miss_probability"),
        (dict(reaction_delay_steps=-1), "reaction_delay_steps"),
        (dict(joy_dead_zone=1.0), "joy_dead_zone"),
        (dict(min_takeover_steps=0), "min_takeover_steps"),
        (dict(kb_brake=0.5), "kb_brake"),
    ]:
        with pytest.raises(ValueError, match=field):
            GateConfig(**kw)


def test_gate_config_presets_resolve_in_one_place():
    cfg = GateConfig()
    assert cfg.deviation_threshold is None
    r = cfg.resolved()
    for k, v in PRESETS_BY_JUDGE[cfg.judge]["frequent-short"].items():
        assert getattr(r, k) == v
    old = GateConfig(judge="proposal").resolved()
    for k, v in STYLE_PRESETS["frequent-short"].items():
        assert getattr(old, k) == v
    rl = GateConfig(style="rare-long", min_takeover_steps=7).resolved()
    assert rl.min_takeover_steps == 7  # explicit override kept
    assert rl.deviation_threshold == PRESETS_BY_JUDGE[rl.judge]["rare-long"]["deviation_threshold"]
    assert rl.deviation_threshold > r.deviation_threshold
    assert GateConfig.from_dict(rl.to_dict()) == rl
    with pytest.raises(ValueError, match="bogus"):
        GateConfig.from_dict({"bogus": 1})


def test_package_import_does_not_import_pygame():
    import subprocess
    import sys

    code = "import sys, haco_jax.human as h; h.GateConfig(); print('pygame' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_make_gate_dispatches_on_kind():
    from haco_jax.human import SimulatedHuman, make_gate

    class Expert:
        def reset(self, env):
            pass

        def act(self, env):
            return np.zeros(2, np.float32)

    gate = make_gate(
        GateConfig(kind="simulated", style="rare-long"), expert=Expert(), forecast_fn=lambda env, a, h: (False, "")
    )
    assert isinstance(gate, SimulatedHuman)
    assert gate.config.min_takeover_steps == STYLE_PRESETS["rare-long"]["min_takeover_steps"]

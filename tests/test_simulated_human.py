"""SimulatedHuman: intervention policy on a small fake lateral-driving world (+ the real env if present).

The fake world: lateral offset ``y`` [m], road edges at +-EDGE; each step ``y += GAIN * steer``.
The fake expert steers back to the centre at a constant acceleration; the fake forecast holds the
proposed action for ``horizon`` steps and reports a road departure.
"""

import numpy as np
import pytest

from haco_jax.human import GateConfig, SimulatedHuman

EDGE, GAIN = 4.0, 0.5


class FakeEnv:
    def __init__(self, y=0.0):
        self.y = float(y)
        self.departures = 0

    def step(self, action):
        self.y += GAIN * float(np.clip(action[1], -1, 1))
        if abs(self.y) > EDGE:
            self.departures += 1
            self.y = float(np.clip(self.y, -EDGE, EDGE))


class FakeExpert:
    def reset(self, env):
        pass

    def act(self, env):
        return np.array([0.5, np.clip(-0.5 * env.y, -1, 1)], np.float32)


def fake_forecast(env, action, horizon_steps=10):
    y = env.y + GAIN * float(np.clip(action[1], -1, 1)) * np.arange(1, horizon_steps + 1)
    return (True, "off_road") if np.any(np.abs(y) > EDGE) else (False, "")


def make(**kw):
    seed = kw.pop("seed", 0)
    return SimulatedHuman(GateConfig(**kw), expert=FakeExpert(), forecast_fn=fake_forecast, seed=seed)


def rollout(gate, agent, n=300, env=None, seed=0):
    """Run ``agent(env, t, rng) -> action`` through the gate; return per-step decisions."""
    env = env or FakeEnv()
    rng = np.random.default_rng(seed)
    gate.reset(env)
    out = []
    for t in range(n):
        a_n = np.asarray(agent(env, t, rng), np.float32)
        d = gate.step(None, a_n, env)
        env.step(d.human_action if d.takeover else a_n)
        out.append(d)
    return out, env


def random_agent(env, t, rng):
    return rng.uniform(-1, 1, 2)


def expert_copy(env, t, rng):
    return FakeExpert().act(env)


def segments(takeovers):
    """Lengths of consecutive takeover runs."""
    runs, n = [], 0
    for x in takeovers:
        if x:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return runs


def test_deterministic_given_seed():
    kw = dict(action_noise_std=0.1, miss_probability=0.5, reaction_delay_steps=1)
    a, _ = rollout(make(seed=3, **kw), random_agent)
    b, _ = rollout(make(seed=3, **kw), random_agent)
    c, _ = rollout(make(seed=4, **kw), random_agent)
    assert [d.takeover for d in a] == [d.takeover for d in b]
    np.testing.assert_array_equal([d.human_action for d in a], [d.human_action for d in b])
    assert [d.cost for d in a] == [d.cost for d in b]
    assert not np.array_equal([d.human_action for d in a], [d.human_action for d in c])


def test_takes_over_when_agent_steers_to_the_edge_and_keeps_car_on_road():
    gate = make(reaction_delay_steps=2)
    ds, env = rollout(gate, lambda env, t, rng: [0.5, 1.0], n=200)
    first = next(i for i, d in enumerate(ds) if d.takeover)
    assert first == 2  # unsafe from step 0 (forecast), acted on after the 2-step reaction delay
    assert ds[first].takeover_start and ds[first].cost > 0
    assert ds[first].info["reason"].startswith("start:danger")
    assert env.departures == 0
    assert np.mean([d.takeover for d in ds]) > 0.9  # the agent never agrees -> human keeps control


def test_no_takeover_when_agent_copies_expert():
    gate = make(action_noise_std=0.1, reaction_delay_steps=2)
    ds, env = rollout(gate, expert_copy, n=300, env=FakeEnv(y=3.0))
    assert not any(d.takeover for d in ds)
    assert gate.total_cost == 0.0 and env.departures == 0


def test_random_agent_mostly_taken_over():
    gate = make()
    ds, env = rollout(gate, random_agent, n=500)
    assert np.mean([d.takeover for d in ds]) > 0.6
    assert env.departures == 0


@pytest.mark.parametrize("min_hold", [1, 5, 12])
def test_min_hold_respected_and_release_after_agreement(min_hold):
    gate = make(min_takeover_steps=min_hold, release_agreement_steps=2, reaction_delay_steps=0, action_noise_std=0.0)
    # one bad proposal (hard left, far from the expert) at t=10, otherwise copy the expert
    agent = lambda env, t, rng: [-1.0, -1.0] if t == 10 else FakeExpert().act(env)
    ds, _ = rollout(gate, agent, n=60)
    runs = segments([d.takeover for d in ds])
    assert len(runs) == 1
    assert ds[10].takeover_start
    # agreement counted from the first takeover step on; hold at least min_hold steps
    assert runs[0] == max(min_hold, 2)


def test_reaction_delay_is_committed():
    gate = make(reaction_delay_steps=3, action_noise_std=0.0)
    agent = lambda env, t, rng: [-1.0, -1.0] if t == 5 else FakeExpert().act(env)
    ds, _ = rollout(gate, agent, n=30)
    starts = [i for i, d in enumerate(ds) if d.takeover_start]
    assert starts == [8]  # triggered at 5, acted on 3 steps later although the agent recovered
    assert ds[8].cost == pytest.approx(0.0, abs=1e-6)  # ...when the agent's action is right again


def badish_agent(env, t, rng):
    a = FakeExpert().act(env)
    return np.clip(a + [0.0, rng.normal(0, 0.4)], -1, 1)


def test_rare_long_intervenes_less_often_but_longer():
    fs = make(style="frequent-short")
    rl = make(style="rare-long")
    ds_fs, _ = rollout(fs, badish_agent, n=1500, seed=1)
    ds_rl, _ = rollout(rl, badish_agent, n=1500, seed=1)
    assert rl.total_takeover_starts < 0.5 * fs.total_takeover_starts
    assert fs.total_takeover_starts > 20 and rl.total_takeover_starts >= 1
    assert np.mean(segments([d.takeover for d in ds_rl])) > 2 * np.mean(segments([d.takeover for d in ds_fs]))
    assert np.all(np.array(segments([d.takeover for d in ds_rl])) >= 30)


def test_miss_probability_one_only_danger_takeovers():
    # braking while the expert accelerates: a deviation (0.5*1.5=0.75 > 0.6) but never dangerous
    brake = lambda env, t, rng: [-1.0, FakeExpert().act(env)[1]]
    gate = make(miss_probability=1.0)
    ds, _ = rollout(gate, brake, n=100)
    assert not any(d.takeover for d in ds)
    assert gate.trigger_counts["missed"] > 0
    ref = make(miss_probability=0.0)
    ds_ref, _ = rollout(ref, brake, n=100)
    assert any(d.takeover for d in ds_ref)
    # dangerous steering is still taken over, and only for danger
    gate = make(miss_probability=1.0)
    ds, env = rollout(gate, random_agent, n=400)
    starts = [d for d in ds if d.takeover_start]
    assert starts and all(d.info["reason"].startswith("start:danger") for d in starts)
    assert env.departures == 0


def test_reset_clears_control_state():
    gate = make(reaction_delay_steps=0)
    env = FakeEnv()
    gate.reset(env)
    assert gate.step(None, [0.5, 1.0], env).takeover
    gate.reset(env)
    d = gate.step(None, FakeExpert().act(env), env)
    assert not d.takeover and not gate.in_control


# ---------------------------------------------------------------- real env (when available)
def _real_env():
    pytest.importorskip("haco_jax.human.expert")
    pytest.importorskip("haco_jax.envs.forecast")
    from haco_jax.envs import make_env

    return make_env()


def test_real_env_steer_to_edge_is_taken_over_and_expert_copy_is_not():
    env = _real_env()
    from haco_jax.human.expert import ExpertDriver

    obs, _ = env.reset(seed=0)
    gate = SimulatedHuman(GateConfig(seed=0))
    gate.reset(env)
    hard = np.array([0.3, 1.0], np.float32)
    took, crashed = False, False
    for t in range(40):
        d = gate.step(obs, hard, env)
        took |= d.takeover
        obs, r, term, trunc, info = env.step(d.human_action if d.takeover else hard)
        if term or trunc:
            crashed = bool(term)
            break
    assert took and not crashed

    obs, _ = env.reset(seed=1)
    gate.reset(env)
    copier = ExpertDriver()
    copier.reset(env)
    n_take = 0
    for t in range(60):
        a = copier.act(env)
        d = gate.step(obs, a, env)
        n_take += d.takeover
        obs, r, term, trunc, info = env.step(d.human_action if d.takeover else a)
        if term or trunc:
            break
    assert n_take == 0
    env.close()


def test_imminent_danger_bypasses_reaction_delay():
    # 2 m from the edge, steering hard toward it: off the road within 5 steps -> reflex
    gate = make(reaction_delay_steps=3, urgent_horizon_steps=5)
    ds, env = rollout(gate, lambda env, t, rng: [0.5, 1.0], n=5, env=FakeEnv(y=2.0))
    assert ds[0].takeover_start and ds[0].info["reason"].endswith(":urgent")
    # ...and with the reflex disabled the delay applies
    gate = make(reaction_delay_steps=3, urgent_horizon_steps=0)
    ds, env = rollout(gate, lambda env, t, rng: [0.5, 1.0], n=5, env=FakeEnv(y=2.0))
    assert [d.takeover_start for d in ds].index(True) == 3


def test_no_danger_takeover_when_expert_action_is_forecast_unsafe_too():
    # a forecast that calls every action unsafe: the agent is not to blame, only deviation counts
    gate = SimulatedHuman(GateConfig(), expert=FakeExpert(), forecast_fn=lambda e, a, h: (True, "x"))
    ds, _ = rollout(gate, expert_copy, n=50)
    assert not any(d.takeover for d in ds)

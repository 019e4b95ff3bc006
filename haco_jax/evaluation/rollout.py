"""Evaluation without the guardian: the deterministic policy drives test scenes alone (docs/design.md §6);
:func:`haco_policy` also gives the sampled (stochastic) policy, for ``haco eval --stochastic``.

``evaluate(policy_fn, env, episodes)`` runs ``episodes`` episodes, episode ``k`` on
``env.reset(seed=seed_offset + k)`` (SafeDriving maps seed ``k`` to test scene ``k mod 50``), and
returns success rate, mean episode cost (safety violation), mean return, route completion, mean
speed and length, plus the per-episode records.

Per episode: ``success`` = arrived (with SafeDriving's default protocol an episode goes on after a
collision, so an arrival may have collided on the way); ``safe_success`` = arrived with zero
episode cost (no collision, no road departure); ``cost`` = the summed ``info["cost"]``;
``collisions`` = contact events (``info["collisions"]`` at the end, else the count of steps with
``info["crashed"]``); ``crashed`` = at least one collision; ``pinned`` = the car stood against an object in its
path (``envs.forecast.stands_against``: < 0.5 m/s, bumper gap < 2.5 m) for :data:`PINNED_S`
seconds in a row (SafeDriving
envs; False elsewhere). ``summarize`` gives their rates / means: ``success_rate``,
``safe_success_rate``, ``mean_cost``, ``collisions_per_episode``, ``crash_rate`` (episodes with a
collision), ``pinned_rate``...
"""

from __future__ import annotations

import time
from typing import Callable, Optional

import numpy as np

PolicyFn = Callable[[np.ndarray], np.ndarray]
#: The test metrics that runs copy into ``summary.json["test"]`` (and TensorBoard).
TEST_KEYS = (
    "success_rate",
    "safe_success_rate",
    "mean_cost",
    "collisions_per_episode",
    "mean_return",
    "route_completion",
    "pinned_rate",
)
#: An episode is *pinned* when the car stood against an object this long [s] (see the docstring).
PINNED_S = 5.0


class PinnedWatch:
    """Counts, step by step, how long the car of a SafeDriving env has stood against an object in
    its path; ``pinned`` turns True once that lasted :data:`PINNED_S`. Other envs: never pinned."""

    def __init__(self, env):
        u = getattr(env, "unwrapped", env)
        self.env = env
        self.active = getattr(u, "vehicle", None) is not None and getattr(u, "road", None) is not None
        self.limit = int(round(PINNED_S / getattr(u, "dt", 0.1)))
        self.count = 0
        self.pinned = False

    def step(self) -> None:
        if not self.active:
            return
        from haco_jax.envs.forecast import stands_against

        against = stands_against(self.env)
        self.count = self.count + 1 if against else 0
        self.pinned = self.pinned or self.count >= self.limit


def run_episode(policy_fn: PolicyFn, env, seed: int, on_reset: Optional[Callable] = None) -> dict:
    """One episode with ``policy_fn(obs) -> action``; returns its summary record.

    ``on_reset(env)``, if given, is called after each reset (e.g. ``ExpertDriver.reset``)."""
    obs, info = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(env)
    episode_return, episode_cost, length, speeds, crashed_steps = 0.0, 0.0, 0, [], 0
    watch = PinnedWatch(env)
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy_fn(obs))
        watch.step()
        episode_return += float(reward)
        episode_cost += float(info.get("cost", 0.0))
        crashed_steps += int(bool(info.get("crashed", False)))
        speeds.append(float(info.get("speed", 0.0)))
        length += 1
    success = bool(info.get("arrived", False))
    collisions = episode_collisions(info, crashed_steps)
    return {
        "seed": int(seed),
        "scene_seed": int(info.get("scene_seed", -1)),
        "success": success,
        "safe_success": bool(success and episode_cost == 0.0),
        "crashed": collisions > 0,
        "collisions": collisions,
        "out_of_road": bool(info.get("out_of_road", False)),
        "pinned": watch.pinned,
        "cost": episode_cost,
        "return": episode_return,
        "route_completion": float(info.get("route_completion", 0.0)),
        "mean_speed": float(np.mean(speeds)) if speeds else 0.0,
        "length": length,
    }


def episode_collisions(last_info: dict, crashed_steps: int = 0) -> int:
    """Collisions (contact events) of an episode: ``info["collisions"]`` of its last step where
    the env reports it, else ``crashed_steps`` (the steps with ``info["crashed"]``)."""
    return int(last_info.get("collisions", crashed_steps))


def summarize(records: list[dict]) -> dict:
    """Aggregate episode records into the test metrics of docs/design.md §6."""

    def mean(key):
        return float(np.mean([r[key] for r in records])) if records else float("nan")

    return {
        "episodes": len(records),
        "success_rate": mean("success"),
        "safe_success_rate": mean("safe_success"),
        "mean_cost": mean("cost"),
        "collisions_per_episode": mean("collisions"),
        "mean_return": mean("return"),
        "route_completion": mean("route_completion"),
        "crash_rate": mean("crashed"),
        "out_of_road_rate": mean("out_of_road"),
        "pinned_rate": mean("pinned") if all("pinned" in r for r in records) else float("nan"),
        "mean_speed": mean("mean_speed"),
        "mean_length": mean("length"),
    }


def evaluate(
    policy_fn: PolicyFn, env, episodes: int, seed_offset: int = 0, on_reset: Optional[Callable] = None
) -> dict:
    """Summary metrics over ``episodes`` episodes plus ``"episodes_detail"`` and wall time."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    start = time.perf_counter()
    records = [run_episode(policy_fn, env, seed_offset + k, on_reset) for k in range(episodes)]
    summary = summarize(records)
    summary["wall_s"] = time.perf_counter() - start
    summary["episodes_detail"] = records
    return summary


def haco_policy(state, deterministic: bool = True, seed: int = 0) -> PolicyFn:
    """The policy of a HACO/SAC-family train state (or a loaded policy file) as ``obs -> action``.

    ``deterministic`` (default): the mode ``tanh(mu)``. Otherwise a sample of the tanh-Gaussian
    per call, from one key stream that starts at ``PRNGKey(seed)`` when this function is called,
    so an evaluation with the same seed and episodes repeats exactly. (The official HACO release
    evaluates with its trainer's exploration on, i.e. sampled actions; our tables use the mode.)
    """
    import jax

    from haco_jax.train_state import act

    key = jax.random.PRNGKey(seed)  # unused by the deterministic policy

    def policy(obs):
        nonlocal key
        action, key = act(state, obs, key, deterministic=deterministic)
        return np.asarray(action)

    return policy

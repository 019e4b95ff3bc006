"""What a SafeDriving step means: contact events, cost, reward, termination and the info dict.

Pure functions of the step's results (see the protocol in :mod:`haco_jax.envs.safe_driving`):
:func:`contact_events` turns the physics sub-steps' contact sets into contact events,
:func:`judge_step` prices the step (reward, cost, arrival, road departure, termination) and
:func:`step_info` builds ``info``.
"""

from __future__ import annotations

from typing import NamedTuple

from haco_jax.config.env import EnvConfig
from haco_jax.envs.route import Route

__all__ = ["ContactEvents", "StepJudgement", "contact_events", "judge_step", "step_info"]


class ContactEvents(NamedTuple):
    crashed: bool  # a new contact event this step (strict protocol: the ego collided)
    in_contact: bool  # the ego touches something this step
    new_contacts: int  # contact events this step (added to ``info["collisions"]``)


class StepJudgement(NamedTuple):
    out_of_road: bool
    arrived: bool
    reward: float
    cost: float
    terminated: bool
    truncated: bool


def contact_events(crash_terminates: bool, ego_crashed: bool, contacts: set[int], prev_contacts: set[int]):
    """Contact events of a policy step from ``contacts`` (the ids touched in its physics
    sub-steps) and ``prev_contacts`` (those of the previous step). With ``crash_terminates``
    (strict protocol) any collision (``ego_crashed``) is one event; otherwise an object counts
    when the contact with it starts."""
    if crash_terminates:  # strict protocol: any collision ends the episode
        crashed = in_contact = bool(ego_crashed)
        new_contacts = 1 if crashed else 0
    else:  # contact events: an object counts when the contact with it starts
        new_contacts = len(contacts - prev_contacts)
        crashed = new_contacts > 0
        in_contact = bool(contacts) or bool(ego_crashed)
    return ContactEvents(crashed, in_contact, new_contacts)


def judge_step(cfg: EnvConfig, route: Route, ego, progress: float, crashed: bool, t: int) -> StepJudgement:
    """Road departure, arrival, reward, cost and termination of a step after which the ego is at
    ``(ego.route_s, ego.route_d)`` with ``ego.speed``, having advanced ``progress`` metres along
    the route; ``t`` is the number of policy steps taken in the episode."""
    out_of_road = bool(abs(ego.route_d) > route.half_width + cfg.out_of_road_margin or ego.route_s < -2.0)
    arrived = bool(
        ego.route_s >= route.length - cfg.arrival_distance
        and not out_of_road
        and not (crashed and cfg.crash_terminates)
    )
    unsafe = crashed or out_of_road
    reward = progress + cfg.speed_reward * ego.speed / cfg.max_speed
    if arrived:
        reward += cfg.arrival_reward
    if unsafe:
        reward -= cfg.crash_penalty
    terminated = bool(arrived or (out_of_road and cfg.out_of_road_terminates) or (crashed and cfg.crash_terminates))
    truncated = bool(t >= cfg.horizon and not terminated)
    cost = 1.0 if unsafe else 0.0
    return StepJudgement(out_of_road, arrived, reward, cost, terminated, truncated)


def step_info(
    ego,
    route: Route,
    arrival_distance: float,
    *,
    crashed,
    out_of_road,
    arrived,
    cost,
    in_contact,
    episode_cost: float,
    collisions: int,
    scene_seed: int,
    steps: int,
) -> dict:
    """The env's ``info`` dict (``progress`` 0.0; ``step`` sets it)."""
    comp = 1.0 if arrived else min(max(ego.route_s / (route.length - arrival_distance), 0.0), 1.0)
    return {
        "crashed": bool(crashed),
        "out_of_road": bool(out_of_road),
        "arrived": bool(arrived),
        "cost": float(cost),
        "in_contact": bool(in_contact),
        "episode_cost": float(episode_cost),
        "collisions": int(collisions),
        "route_completion": float(comp),
        "speed": float(ego.speed),
        "scene_seed": int(scene_seed),
        "steps": int(steps),
        "progress": 0.0,
    }

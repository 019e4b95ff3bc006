"""`PersonHuman`: a simulated copilot who takes over where a person in the passenger seat would.

The default simulated human (``GateConfig.judge = "person"``, since December 19, 2026; the judge
before it, ``"behaviour"``, stays selectable). It is :class:`~haco_jax.human.behaviour.BehaviourHuman`
-- the same motion EMA, danger forecast and reflex, off-road drift, heading and crawl triggers,
reaction delay, noisy expert action and release rule -- with four changes, each measured by
``experiments/probes/gate_sanity.py`` (P6, P7):

* **Another sound line is not a deviation.** The car's proposals are compared with the expert's
  action *and* each of its sound alternatives (:meth:`ExpertDriver.lane_keeping_actions`:
  keeping the current lane behind its leader; a lane change MOBIL deems safe; holding the
  current line within 0.25 lane widths of the centre), and the judged RMS deviation is the
  least over these lines of the RMS over the window -- the car must follow *one* sound line
  over the window, not hop between them (an erratic car still strays from each). So a car that
  keeps a safe lane where the expert would change, changes lane where it would not, or drives
  0.6 m off the centre, is not taken over (P6). The alternatives count only while the car's
  path is not blocked (the next item); the window and threshold are the behaviour judge's.
* **A stopped car or cone row ahead is seen seconds before.** A static object, or a vehicle slower
  than :data:`STOPPED_SPEED`, ahead in the car's path (its body overlaps where the car will be,
  extrapolating the car's drift relative to the road) is a *hazard* when the car would reach it
  within ``hazard_lead_s`` at its speed, stopping short of it would take more than
  ``hazard_decel`` (m/s^2), and the car is not handling it -- it brakes with less than 80% of
  what the stop needs while the expert would brake clearly harder (by 1 m/s^2) or steer round
  it: the copilot takes over, after
  its reaction delay (P7: the median lead before the would-be contact is >= 2 s). Holding on, it
  hands back only once the car has passed the object (or stopped short of it) and its proposals
  agree with the expert's (the alternatives do not count while such an object is within 1.5
  ``hazard_lead_s`` of travel).
* **Crawling behind a slower leader in a sound lane is not "too slow"**: the crawl trigger takes
  the least acceleration of the sound actions as the expert's.
* **The driving is judged afresh after a hand-back**: the deviation window starts empty (the
  proposals made while the copilot drove do not trigger the next takeover). While a stopped
  object blocks the car's path, the deviation rule waits and the hazard rule decides.
* **Straddling a lane line** is tolerated ``lane_patience_steps`` (3 s in the presets here; 1.5 s
  for the behaviour judge: a lane change crosses in < 1 s).
* **A car stopped against an object is taken over and got out.** Standing (< 0.5 m/s) with an
  object in its path within 2.5 m (``envs.forecast.stands_against``) for
  ``stuck_patience_steps``, the car is taken over; the expert backs it out (vehicle v2 has a
  reverse gear) and drives round; the copilot holds on until the expert's back-out is over.

Trigger counts (``trigger_counts``): the behaviour judge's plus ``hazard`` and ``stuck``.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from haco_jax.human.behaviour import BehaviourHuman

__all__ = ["PersonHuman", "STOPPED_SPEED", "HAZARD_MARGIN_M", "path_hazard"]

#: A vehicle slower than this [m/s] counts as a stopped object (a hazard like a broken-down car).
STOPPED_SPEED = 1.0
#: The bumper gap [m] a safe stop keeps to a stopped object (the stopping distance's margin).
HAZARD_MARGIN_M = 4.0
#: The lines a proposal is compared with: the expert's action, then its sound alternatives
#: (:data:`haco_jax.human.expert.ExpertDriver.ALTERNATIVES`).
_LINES = ("expert", "keep", "left", "right", "hold")
#: The deviation rule judges the car from this many proposals on (0.3 s; a person sees erratic
#: steering at once).
JUDGED_MIN_STEPS = 3
#: Below this speed [m/s] the car is not heading into anything (the stuck rule takes over).
MOVING_SPEED = 0.5
#: The car handles a stopped object ahead when it brakes with at least this share of what the
#: stop needs ...
HAZARD_BRAKE_SHARE = 0.8
#: ... or within this [m/s^2] of the expert's braking while the expert keeps its lane.
HAZARD_BRAKE_SLACK = 1.0
#: Static objects within this [m] after a hazard's object belong to it (a row of cones).
GROUP_M = 8.0
#: Lateral clearance [m] beyond the two half widths under which an object is in the car's path.
PATH_CLEARANCE_M = 0.3


def path_hazard(env, lead_s: float) -> tuple[float, Optional[object]]:
    """The nearest static or stopped object ahead in the ego's path and its bumper gap [m].

    In the path: its body overlaps (within :data:`PATH_CLEARANCE_M`) the ego's lateral position
    extrapolated to when the ego reaches it, holding the ego's drift relative to the road
    (``speed * sin(heading error)`` m/s sideways) for at most ``lead_s`` s. ``(inf, None)`` if none.
    """
    from highway_env.vehicle.objects import Obstacle  # lazy: importing the gates needs no pygame

    u = env.unwrapped
    ego, road, route = u.vehicle, u.road, u.route
    objs = road._objs
    if not objs:
        return float("inf"), None
    ds = road._s - ego.route_s
    ahead = (ds > 0) & road._not_ego
    if not ahead.any():
        return float("inf"), None
    herr = (ego.heading - route.heading_at(ego.route_s) + math.pi) % (2 * math.pi) - math.pi
    v = max(float(ego.speed), 0.0)
    best, best_obj = float("inf"), None
    for i in np.flatnonzero(ahead).tolist():
        o = objs[i]
        if not (isinstance(o, Obstacle) or float(o.speed) < STOPPED_SPEED):
            continue
        gap = ds[i] - 0.5 * (ego.LENGTH + o.LENGTH)
        t = min(max(gap, 0.0) / max(v, 0.1), lead_s)
        d_then = ego.route_d + v * math.sin(herr) * t
        if abs(road._d[i] - d_then) < road._hw[i] + 0.5 * ego.WIDTH + PATH_CLEARANCE_M and gap < best:
            best, best_obj = float(gap), o
    return best, best_obj


class PersonHuman(BehaviourHuman):
    """Simulated copilot who takes over where a person would (see the module docstring)."""

    JUDGE = "person"

    def __init__(self, *args, **kwargs) -> None:
        self._hazard_obj = None  # the stopped object the pending / current hazard takeover is for
        super().__init__(*args, **kwargs)
        self.trigger_counts.update(hazard=0, stuck=0)

    def _reset_windows(self) -> None:  # a new episode (BehaviourHuman calls it from reset)
        super()._reset_windows()
        # per step: the squared deviation of the proposal from each line (_LINES), inf where
        # the line did not apply
        self._line_sq: deque = deque(maxlen=self._sq_devs.maxlen)
        self._hazard_obj = None

    def _rms(self, n: int) -> float:
        """The least, over the sound lines, of the RMS deviation over the last ``n`` proposals."""
        recent = list(self._line_sq)[-n:]
        if not recent:
            return 0.0
        return float(np.sqrt(np.min(np.mean(np.stack(recent), axis=0))))

    def _clear_state(self) -> None:
        super()._clear_state()
        self._stuck_count = 0
        self._alternatives: dict = {}
        self._blocked_now = False

    # ------------------------------------------------------------------ judgements
    def _hazard(self, env):
        """The stopped object in the car's path (this step's :func:`path_hazard`) that the car is
        heading into without stopping for it, or None."""
        cfg = self.config
        gap, obj = self._path_now
        if obj is None:
            return None
        v = max(float(env.unwrapped.vehicle.speed), 0.0)
        if v < MOVING_SPEED or gap / v > cfg.hazard_lead_s:
            return None
        need = v * v / (2.0 * max(gap - HAZARD_MARGIN_M, 0.5))  # [m/s^2] to stop with the margin
        max_accel = env.unwrapped.env_config.max_accel
        braking = -float(self._motion_now[0]) * max_accel
        expert_braking = -float(self._expert_now[0]) * max_accel
        # not handled: the car brakes short of what the stop needs, and the expert would either
        # brake clearly harder or steer round it (change lanes)
        unhandled = braking < HAZARD_BRAKE_SHARE * need and (
            expert_braking > braking + HAZARD_BRAKE_SLACK or getattr(self.expert, "changing_lane", False)
        )
        return obj if need > cfg.hazard_decel and unhandled else None

    def _stuck(self, env) -> bool:
        """The car has stood against an object in its path for ``stuck_patience_steps``."""
        from haco_jax.envs.forecast import stands_against

        stuck = stands_against(env)
        self._stuck_count = self._stuck_count + 1 if stuck else 0
        return self._stuck_count >= self.config.stuck_patience_steps

    @staticmethod
    def _still_ahead(env, obj) -> bool:
        """``obj`` (or None) is not yet passed -- the rear of it, or of a static object within
        :data:`GROUP_M` after it (the rest of a cone row), is ahead of the car's rear -- and the
        car has not stopped short of it."""
        if obj is None:
            return False
        from highway_env.vehicle.objects import Obstacle

        u = env.unwrapped
        ego = u.vehicle
        group = [obj] + [
            o for o in u.road.objects if isinstance(o, Obstacle) and 0.0 < o.route_s - obj.route_s < GROUP_M
        ]
        end = max(o.route_s + 0.5 * o.LENGTH for o in group)
        passed = ego.route_s - 0.5 * ego.LENGTH > end
        stopped_short = abs(ego.speed) < MOVING_SPEED and ego.bumper_gap(obj) > HAZARD_MARGIN_M / 2
        return not (passed or stopped_short)

    def deviation(self, agent_action, expert_action) -> float:
        """The weighted distance to the nearest of the expert's action and its sound alternatives
        (this step's; the judged windows use :meth:`_rms`)."""
        dev = super().deviation(agent_action, expert_action)
        for alt in self._alternatives.values():
            dev = min(dev, super().deviation(agent_action, alt))
        return dev

    def _blocked(self, env) -> bool:
        """A stopped object in the car's path (this step's :func:`path_hazard`) is near enough
        that keeping the lane is not sound: within the distance of ``1.5 * hazard_lead_s`` at the
        car's speed (+ the margin)."""
        cfg = self.config
        gap, obj = self._path_now
        v = max(float(env.unwrapped.vehicle.speed), 0.0)
        return obj is not None and gap <= 1.5 * cfg.hazard_lead_s * v + HAZARD_MARGIN_M

    def _deviating(self, env) -> bool:
        """As the behaviour judge's, judged from :data:`JUDGED_MIN_STEPS` proposals on (the
        window starts afresh at each hand-back), and not while a stopped object blocks the car's
        path: then the hazard rule decides (the expert's lane change round it is not the car's
        only choice until the car would reach it within ``hazard_lead_s``)."""
        cfg = self.config
        if self._blocked_now or len(self._line_sq) < min(JUDGED_MIN_STEPS, cfg.judge_window_steps):
            return False
        return self._rms(cfg.judge_window_steps) > cfg.deviation_threshold

    def _too_slow(self, env, motion, a_e) -> bool:
        """As the behaviour judge's, with the least acceleration of the sound actions as the
        expert's: a car that keeps its lane behind a slower leader is not crawling."""
        go = min([float(a_e[0])] + [float(a[0]) for a in self._alternatives.values()])
        return super()._too_slow(env, motion, np.array([go, a_e[1]]))

    def _expert_and_human_action(self, env):
        a_e, a_h = super()._expert_and_human_action(env)
        self._path_now = path_hazard(env, self.config.hazard_lead_s)  # once per step, for all rules
        blocked = self._blocked_now = self._blocked(env)
        lane_keeping = getattr(self.expert, "lane_keeping_actions", None)
        self._alternatives = {} if blocked or lane_keeping is None else lane_keeping(env)
        sq = np.full(len(_LINES), np.inf)
        for j, line in enumerate(_LINES):
            a = a_e if line == "expert" else self._alternatives.get(line)
            if a is not None:
                sq[j] = super().deviation(self._proposal_now, a) ** 2
        self._line_sq.append(sq)
        return a_e, a_h

    def _behaviour_trigger(self, env, motion, a_e):
        self._motion_now = motion
        self._expert_now = a_e
        if self._stuck(env):
            self.trigger_counts["stuck"] += 1
            return True, "stuck", False
        hazard_obj = self._hazard(env)
        if hazard_obj is not None:
            self._hazard_obj = hazard_obj
            self.trigger_counts["hazard"] += 1
            return True, "hazard", self._urgent(env, motion, a_e)
        return super()._behaviour_trigger(env, motion, a_e)

    def _decide(self, obs, agent_action, env):
        self._proposal_now = np.asarray(agent_action, np.float64)
        self._motion_now = self._smoothed(self._proposal_now)
        takeover, a_h, info = super()._decide(obs, agent_action, env)
        if info.get("reason") == "release":
            if getattr(self.expert, "recovering", False) or self._still_ahead(env, self._hazard_obj):
                # the expert is still backing the car out, or the stopped object this takeover
                # is for is not passed yet: hold on (the release is undone)
                self.in_control, self._held = True, self.config.min_takeover_steps
                info["reason"] = "hold"
                return True, a_h, info
            self._hazard_obj = None
            self._sq_devs.clear()  # handed back: the car's driving is judged afresh
            self._line_sq.clear()
        return takeover, a_h, info

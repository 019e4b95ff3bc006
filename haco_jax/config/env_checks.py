"""The checks of an :class:`~haco_jax.config.env.EnvConfig`: every field's type and range, one
line naming the field on a bad value (``EnvConfig.__post_init__`` runs them). The choice fields'
values come from :mod:`haco_jax.config.env`'s ``CHOICES``."""

from __future__ import annotations

from typing import Any

from haco_jax.config.validation import check_min_max, field_choices, require


def validate_env_config(cfg: Any) -> None:
    """Check (and normalise: lists to tuples) every field of an :class:`EnvConfig`; one-line ``ValueError``
    on a bad value."""
    choices = field_choices(type(cfg))  # SPLITS, VEHICLES, OBSERVATIONS of haco_jax.config.env
    require(cfg.split in choices["split"], cfg, "split", "'train' or 'test'", cfg.split)
    if cfg.scene_seeds is not None:
        if isinstance(cfg.scene_seeds, list):
            object.__setattr__(cfg, "scene_seeds", tuple(cfg.scene_seeds))
        ok = (
            isinstance(cfg.scene_seeds, tuple)
            and len(cfg.scene_seeds) > 0
            and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in cfg.scene_seeds)
        )
        require(ok, cfg, "scene_seeds", "None or a non-empty tuple of non-negative ints", cfg.scene_seeds)
    require(
        isinstance(cfg.num_scenes_per_split, int) and 1 <= cfg.num_scenes_per_split <= 10_000,
        cfg,
        "num_scenes_per_split",
        "an int in [1, 10000]",
        cfg.num_scenes_per_split,
    )
    for f in ("train_seed_start", "test_seed_start"):
        v = getattr(cfg, f)
        require(isinstance(v, int) and v >= 0, cfg, f, "a non-negative int", v)
    a0, a1 = cfg.train_seed_start, cfg.train_seed_start + cfg.num_scenes_per_split
    b0, b1 = cfg.test_seed_start, cfg.test_seed_start + cfg.num_scenes_per_split
    require(
        a1 <= b0 or b1 <= a0,
        cfg,
        "test_seed_start",
        "such that train and test seed ranges do not overlap",
        cfg.test_seed_start,
    )
    for f in (
        "num_blocks_range",
        "lanes_range",
        "lane_width_range",
        "curve_radius_range",
        "curve_angle_range",
        "straight_length_range",
        "traffic_speed_range",
    ):
        v = getattr(cfg, f)
        if isinstance(v, list):
            object.__setattr__(cfg, f, tuple(v))
    check_min_max(cfg, "num_blocks_range", cfg.num_blocks_range, 1, 12)
    require(
        all(isinstance(v, int) for v in cfg.num_blocks_range),
        cfg,
        "num_blocks_range",
        "a tuple of ints",
        cfg.num_blocks_range,
    )
    check_min_max(cfg, "lanes_range", cfg.lanes_range, 1, 6)
    require(all(isinstance(v, int) for v in cfg.lanes_range), cfg, "lanes_range", "a tuple of ints", cfg.lanes_range)
    check_min_max(cfg, "lane_width_range", cfg.lane_width_range, 2.5, 5.0)
    check_min_max(cfg, "curve_radius_range", cfg.curve_radius_range, 20.0, 1000.0)
    check_min_max(cfg, "curve_angle_range", cfg.curve_angle_range, 5.0, 120.0)
    check_min_max(cfg, "straight_length_range", cfg.straight_length_range, 10.0, 1000.0)
    require(
        20.0 <= cfg.start_straight_length <= 500.0,
        cfg,
        "start_straight_length",
        "in [20, 500]",
        cfg.start_straight_length,
    )
    require(0.0 <= cfg.traffic_density <= 1.0, cfg, "traffic_density", "in [0, 1]", cfg.traffic_density)
    require(0.0 <= cfg.obstacle_probability <= 1.0, cfg, "obstacle_probability", "in [0, 1]", cfg.obstacle_probability)
    require(0.0 < cfg.max_speed <= 40.0, cfg, "max_speed", "in (0, 40]", cfg.max_speed)
    check_min_max(cfg, "traffic_speed_range", cfg.traffic_speed_range, 0.0, cfg.max_speed)
    require(isinstance(cfg.horizon, int) and cfg.horizon >= 1, cfg, "horizon", "an int >= 1", cfg.horizon)
    require(
        isinstance(cfg.policy_frequency, int) and 1 <= cfg.policy_frequency <= 100,
        cfg,
        "policy_frequency",
        "an int in [1, 100]",
        cfg.policy_frequency,
    )
    require(
        isinstance(cfg.simulation_frequency, int)
        and cfg.simulation_frequency >= cfg.policy_frequency
        and cfg.simulation_frequency % cfg.policy_frequency == 0
        and cfg.simulation_frequency <= 200,
        cfg,
        "simulation_frequency",
        "an int multiple of policy_frequency, <= 200",
        cfg.simulation_frequency,
    )
    require(
        cfg.spawn_lane_index is None or (isinstance(cfg.spawn_lane_index, int) and cfg.spawn_lane_index >= 0),
        cfg,
        "spawn_lane_index",
        "None or an int >= 0",
        cfg.spawn_lane_index,
    )
    require(0.0 <= cfg.initial_speed <= cfg.max_speed, cfg, "initial_speed", "in [0, max_speed]", cfg.initial_speed)
    require(
        0.0 < cfg.ego_target_speed <= cfg.max_speed,
        cfg,
        "ego_target_speed",
        "in (0, max_speed]",
        cfg.ego_target_speed,
    )
    require(0.0 < cfg.max_accel <= 20.0, cfg, "max_accel", "in (0, 20]", cfg.max_accel)
    require(0.0 < cfg.max_steer <= 1.0472, cfg, "max_steer", "in (0, pi/3]", cfg.max_steer)
    require(-1.0 <= cfg.out_of_road_margin <= 3.0, cfg, "out_of_road_margin", "in [-1, 3]", cfg.out_of_road_margin)
    require(0.5 <= cfg.arrival_distance <= 50.0, cfg, "arrival_distance", "in [0.5, 50]", cfg.arrival_distance)
    for f in ("speed_reward", "arrival_reward", "crash_penalty"):
        v = getattr(cfg, f)
        require(isinstance(v, (int, float)) and v >= 0, cfg, f, "a float >= 0", v)
    require(
        isinstance(cfg.lidar_beams, int) and 4 <= cfg.lidar_beams <= 1024,
        cfg,
        "lidar_beams",
        "an int in [4, 1024]",
        cfg.lidar_beams,
    )
    require(0.0 < cfg.lidar_range <= 200.0, cfg, "lidar_range", "in (0, 200]", cfg.lidar_range)
    require(cfg.vehicle in choices["vehicle"], cfg, "vehicle", f"one of {choices['vehicle']}", cfg.vehicle)
    require(
        cfg.observation in choices["observation"],
        cfg,
        "observation",
        f"one of {choices['observation']}",
        cfg.observation,
    )
    require(
        isinstance(cfg.perception_range, (int, float)) and 0.0 < cfg.perception_range <= 200.0,
        cfg,
        "perception_range",
        "in (0, 200]",
        cfg.perception_range,
    )
    require(
        isinstance(cfg.screen_width, int) and 64 <= cfg.screen_width <= 4096,
        cfg,
        "screen_width",
        "an int in [64, 4096]",
        cfg.screen_width,
    )
    require(
        isinstance(cfg.screen_height, int) and 64 <= cfg.screen_height <= 4096,
        cfg,
        "screen_height",
        "an int in [64, 4096]",
        cfg.screen_height,
    )
    require(0.5 <= cfg.scaling <= 50.0, cfg, "scaling", "in [0.5, 50]", cfg.scaling)

"""Rendering of the SafeDriving env: highway-env's viewer, drawing the route ahead of the ego."""

from __future__ import annotations

import numpy as np
from highway_env.envs.common.graphics import EnvViewer
from highway_env.road.graphics import RoadGraphics

__all__ = ["SafeDrivingViewer"]


class SafeDrivingViewer(EnvViewer):
    """highway-env viewer that draws offscreen even with SDL ``dummy`` and looks ahead."""

    ROUTE_COLOR = (90, 160, 255)

    def __init__(self, env, config=None):
        super().__init__(env, config)
        if self.offscreen:
            self.enabled = True  # highway-env disables drawing under SDL_VIDEODRIVER=dummy

    def window_position(self) -> np.ndarray:
        env = self.env
        ego = env.vehicle
        if ego is None or env.route is None:
            return np.zeros(2)
        ahead = env.route.point_at(ego.route_s + 30.0)
        return 0.5 * (ego.position + ahead) if np.linalg.norm(ahead - ego.position) < 80 else ego.position

    def display(self) -> None:
        if not self.enabled:
            return
        import pygame

        env = self.env
        surf = self.sim_surface
        surf.move_display_window_to(self.window_position())
        RoadGraphics.display(env.road, surf)
        ego = env.vehicle
        r = env.route
        ss = np.arange(ego.route_s, min(ego.route_s + 150.0, r.length), 5.0)
        if len(ss) >= 2:
            pts = [surf.vec2pix(r.point_at(s)) for s in ss]
            pygame.draw.lines(surf, self.ROUTE_COLOR, False, pts, 2)
        RoadGraphics.display_road_objects(env.road, surf, offscreen=self.offscreen)
        RoadGraphics.display_traffic(
            env.road, surf, simulation_frequency=env.config["simulation_frequency"], offscreen=self.offscreen
        )
        if not self.offscreen:
            self.screen.blit(surf, (0, 0))
            pygame.display.flip()

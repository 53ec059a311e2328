"""The range ring's geometry: where each ray of ``ranges (n_rays,)`` looks.

Ray ``k`` looks at bearing ``β_k = 2 π k / n_rays`` rad counter-clockwise from straight ahead
(:class:`sfm_envs.robots.wander_robot.WanderRobot`); here wrapped to ``(-π, π]`` so that a
sector "within ±θ of ahead" is ``|β_k| <= θ``. The teacher's sectors, the scripted takeover's
front distance and the skills' nearest-range-ahead feature all read the ring through these, so
they agree on which rays are "in front".
"""

from __future__ import annotations

import numpy as np

__all__ = ["ray_bearings", "sector"]


def ray_bearings(n_rays: int) -> np.ndarray:
    """``β (n_rays,)`` rad in ``(-π, π]``: the bearing of each ray from straight ahead."""
    b = 2 * np.pi * np.arange(int(n_rays)) / int(n_rays)
    return np.where(b > np.pi, b - 2 * np.pi, b)


def sector(n_rays: int, half_angle: float) -> np.ndarray:
    """``(n_rays,)`` bool: the rays within ``±half_angle`` rad of straight ahead
    (``|β_k| <= half_angle``, with a margin for the rays exactly on the edge)."""
    return np.abs(ray_bearings(n_rays)) <= half_angle + 1e-9

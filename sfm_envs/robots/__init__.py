"""Robots built on :class:`sfm_envs.sim.Simulation`."""

from sfm_envs.robots.puma import Puma560

__all__ = ["Puma560"]

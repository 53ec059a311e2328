"""Robots built on :class:`sfm_envs.sim.Simulation`."""

from sfm_envs.robots.puma import Puma560
from sfm_envs.robots.wander_robot import WanderRobot

__all__ = ["Puma560", "WanderRobot"]

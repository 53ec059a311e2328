"""``sfm_envs/Wander-v0`` and what only it uses.

* :mod:`.env`: :class:`WanderEnv`, the environment (spaces, stall detector, reward, resets);
* :mod:`.arena`: the seeded Wander arenas (:func:`generate_arena`, :class:`Arena`);
* :mod:`.metrics`: Wander episode metrics (coverage, collisions, stalls, jams and escapes);
* :mod:`.rays`: the range ring's bearings and sectors (:func:`ray_bearings`, :func:`sector`).

The robot is :mod:`sfm_envs.robots.wander_robot`; its operators (the teacher and the naive
avoider) are :mod:`sfm_envs.operators.wander`.
"""

from sfm_envs.envs.wander.env import (
    REWARD_COLLISION,
    REWARD_NEW_CELL,
    REWARD_STALL_PER_S,
    WanderEnv,
)
from sfm_envs.envs.wander.rays import ray_bearings, sector

__all__ = ["WanderEnv", "REWARD_NEW_CELL", "REWARD_COLLISION", "REWARD_STALL_PER_S",
           "ray_bearings", "sector"]

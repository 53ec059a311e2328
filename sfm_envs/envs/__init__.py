"""The registered Gymnasium environments."""

from sfm_envs.envs.puma_wrist import PumaWristEnv
from sfm_envs.envs.wander import WanderEnv

__all__ = ["PumaWristEnv", "WanderEnv"]

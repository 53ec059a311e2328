"""The registered Gymnasium environments."""

from sfm_envs.envs.puma_wrist import PumaWristEnv

__all__ = ["PumaWristEnv"]

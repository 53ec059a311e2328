"""Command-line tools: thin argument parsers and report formatters over ``sfm_toolkit`` (which
joins the environments' recordings, ``sfm_envs``, and the algorithms, ``calibration``):
``sfm-calibrate`` (:mod:`sfm_cli.calibrate`) and ``sfm-skills`` (:mod:`sfm_cli.skills`), with one
error convention (:mod:`sfm_cli.errors`).
"""

__all__: list[str] = []

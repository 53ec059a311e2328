"""``python -m sfm_envs.recording`` is ``sfm-record``."""

import sys

from sfm_envs.recording.cli import record_main

sys.exit(record_main())

"""``make demo``: the main end-to-end job, headless.

The paper's experiment on the simulated PUMA 560: record the waving trials and static poses,
calibrate the wrist sensor by shape from motion and by least squares, and print Table 1
(:mod:`demos.calibrate_wrist`). Outputs go to ``out/wrist/``.
"""

from __future__ import annotations

import sys

from demos.calibrate_wrist import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""``make demo``: the main end-to-end job, headless.

Until the PUMA wrist-calibration demo lands, it prints the paper's Table 1 from the simulated
strain-gauge sensor: shape-from-motion against least squares at 9.26 N and 25.24 N.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "calibration_accuracy.py"


def main() -> None:
    sys.argv = [str(BENCHMARK), "--quick"]
    runpy.run_path(str(BENCHMARK), run_name="__main__")


if __name__ == "__main__":
    main()

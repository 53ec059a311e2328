"""A real X display for GUI tests: Xvfb on a free display number, keys typed with xdotool.

The tests skip only where ``Xvfb`` or ``xdotool`` is not on PATH (``.ci/run`` installs the
Debian packages xvfb and xdotool, so CI runs them).
"""

from __future__ import annotations

import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from gui_session import free_display


@pytest.fixture(scope="session")
def display(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``":N"``, an Xvfb display of this test session (stopped at its end)."""
    missing = [tool for tool in ("Xvfb", "xdotool") if shutil.which(tool) is None]
    if missing:
        pytest.skip(f"{' and '.join(missing)} not on PATH: GUI tests need the Debian packages "
                    "xvfb and xdotool (apt-get install -y xvfb xdotool; .ci/run does this)")
    # stderr to a file, not a pipe nobody reads: a full pipe would block the server
    log = tmp_path_factory.mktemp("xvfb") / "stderr.log"
    for _attempt in range(3):  # another process may take the number between check and start
        n = free_display()
        # -noreset: by default the server resets when its last client leaves (every xdotool
        # call while no window is open) and refuses connections meanwhile; a GUI starting then
        # died with "cannot connect to X server" (2 of 5 runs on a loaded machine)
        with log.open("ab") as err:
            proc = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "1280x1024x24",
                                     "-nolisten", "tcp", "-noreset"], stdout=subprocess.DEVNULL,
                                    stderr=err)
        sock = Path(f"/tmp/.X11-unix/X{n}")
        t0 = time.monotonic()  # 60 s: a hang guard, Xvfb starts in well under 1 s
        while not sock.exists() and proc.poll() is None and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        if proc.poll() is None and sock.exists():
            break
        proc.kill()
        proc.wait()
    else:
        pytest.fail("Xvfb did not start on any of three display numbers:\n"
                    + log.read_text(errors="replace")[-4000:])
    try:
        yield f":{n}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()

"""Frame rate of ``render_mode="human"`` (the PyBullet GUI) under Xvfb, old and new GUI settings.

For every environment and both settings the script runs a child process on its own Xvfb
display and measures

``free steps/s``
    ``env.step`` with a zero action as fast as it goes, for ``--seconds`` seconds;
``teleop steps/s``
    the real teleoperation loop, ``sfm_envs.recording.record(..., device="keyboard",
    realtime=True)`` with nobody at the keys, for ``--steps`` steps (from the first to the last
    poll of the keys, so the reset that builds the world is not counted); it keeps up
    when this equals the control rate (Wander-v0: 20 Hz, PumaWrist-v0: 50 Hz, FingerPress-v0:
    100 Hz). The first seconds after the window opens are slower (measured: 45 ms of work per
    Wander step, then 6.5 ms), so ``steady`` gives the rate over the second half of the steps;
``render fps``
    frames the OpenGL driver drew per second during the run, read from Mesa's own counter
    (``GALLIUM_HUD=fps`` with ``GALLIUM_HUD_DUMP_DIR``; needs a Gallium driver such as
    llvmpipe, the software renderer Xvfb uses): median of the 1 s samples.

``old`` is the GUI as it was before (only the side panels off: ``COV_ENABLE_GUI 0``, PyBullet's
default 1024 x 768 window with shadows and the preview windows' flags on); ``new`` is
``sfm_envs.sim.GUI_OPTIONS`` and ``GUI_VISUALIZER_FLAGS``; ``new-1024`` (``--settings old new
new-1024``) the new flags in the default window size. Needs ``Xvfb`` on PATH (Debian
package xvfb). Timings are wall clock on a shared machine: run it with ``nice`` and expect noise.

    nice python benchmarks/gui_frame_rate.py [--envs sfm_envs/Wander-v0 ...] [--seconds 5]
        [--steps 100] [--settings old new new-1024]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402

DEPENDS_ON = ["sfm_envs/sim.py", "sfm_envs/teleop", "sfm_envs/recording"]

OLD_OPTIONS = ""
SETTINGS = ("old", "new", "new-1024")


def _free_display() -> int:
    """A display number with no X server (no lock file, no socket)."""
    for n in range(150, 400):
        if not (Path(f"/tmp/.X{n}-lock").exists() or Path(f"/tmp/.X11-unix/X{n}").exists()):
            return n
    raise RuntimeError("no free X display number between :150 and :399.")


def _start_xvfb() -> tuple[subprocess.Popen, str]:
    if shutil.which("Xvfb") is None:
        sys.exit("gui_frame_rate: Xvfb not found on PATH (apt-get install xvfb).")
    n = _free_display()
    proc = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "1280x1024x24", "-nolisten",
                             "tcp"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sock = Path(f"/tmp/.X11-unix/X{n}")
    t0 = time.monotonic()
    while not sock.exists():
        if proc.poll() is not None or time.monotonic() - t0 > 20:
            proc.kill()
            raise RuntimeError(f"Xvfb :{n} did not start.")
        time.sleep(0.05)
    return proc, f":{n}"


def child(env_id: str, setting: str, seconds: float, steps: int) -> dict[str, float]:
    """Runs inside the Xvfb child process: the two loops of the module docstring."""
    import gymnasium as gym
    import numpy as np
    import pybullet

    import sfm_envs.sim as sim

    if setting == "old":
        sim.GUI_OPTIONS = OLD_OPTIONS
        sim.GUI_VISUALIZER_FLAGS = {pybullet.COV_ENABLE_GUI: 0}
    elif setting == "new-1024":  # the new flags in PyBullet's default window size
        sim.GUI_OPTIONS = OLD_OPTIONS
    from sfm_envs.recording import record

    env = gym.make(env_id, render_mode="human")
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
    dt = env.unwrapped.sim.control_dt
    for _ in range(20):
        env.step(zero)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(zero)
        n += 1
    free = n / (time.perf_counter() - t0)
    env.close()
    # time stamps of the device's polls: the loop's rate without the reset (world building)
    from sfm_envs.teleop.keyboard import KeyboardDevice

    stamps: list[float] = []
    poll = KeyboardDevice.action

    def timed(self: KeyboardDevice, obs: object) -> np.ndarray:
        stamps.append(time.perf_counter())
        return poll(self, obs)

    KeyboardDevice.action = timed  # type: ignore[method-assign]
    with tempfile.TemporaryDirectory() as data, open(os.devnull, "w") as quiet, \
            contextlib.redirect_stdout(quiet):
        summary = record(env_id, "bench/gui-frame-rate-v0", device="keyboard", episodes=1,
                         data_path=data, realtime=True, max_episode_steps=steps,
                         progress=False)
    assert len(stamps) == summary.steps == steps, (len(stamps), summary.steps, steps)
    half = stamps[len(stamps) // 2:]
    return {"free": free, "teleop": (len(stamps) - 1) / (stamps[-1] - stamps[0]),
            "steady": (len(half) - 1) / (half[-1] - half[0]), "target": 1.0 / dt}


def measure(env_id: str, setting: str, seconds: float, steps: int,
            display: str) -> dict[str, float]:
    """One child process on ``display``; its figures plus the render fps from Mesa's HUD."""
    with tempfile.TemporaryDirectory() as hud:
        env = dict(os.environ, DISPLAY=display, GALLIUM_HUD="fps", GALLIUM_HUD_DUMP_DIR=hud,
                   GALLIUM_HUD_PERIOD="1")
        proc = subprocess.run(
            [sys.executable, __file__, "--child", env_id, "--setting", setting,
             "--seconds", str(seconds), "--steps", str(steps)],
            env=env, capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise RuntimeError(f"{env_id} {setting}: child failed:\n{proc.stderr[-3000:]}")
        line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
        out = json.loads(line[len("RESULT "):])
        fps_file = Path(hud) / "fps"
        samples = [float(x) for x in fps_file.read_text().split()] if fps_file.exists() else []
    # the first samples cover start-up (window creation, world building)
    out["fps"] = statistics.median(samples[2:]) if len(samples) > 2 else float("nan")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--envs", nargs="*", default=None, help="env ids (default: all)")
    p.add_argument("--seconds", type=float, default=5.0, help="length of the free loop")
    p.add_argument("--steps", type=int, default=200, help="steps of the teleop loop")
    p.add_argument("--settings", nargs="*", default=["old", "new"], choices=SETTINGS)
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    p.add_argument("--setting", default="new", choices=SETTINGS, help=argparse.SUPPRESS)
    p.add_argument("--repeats", type=int, default=3,
                   help="runs per environment and setting, interleaved (median and range)")
    add_arguments(p)
    a = p.parse_args()
    if a.child is not None:
        print("RESULT " + json.dumps(child(a.child, a.setting, a.seconds, a.steps)), flush=True)
        return
    import sfm_envs

    if a.smoke:
        # one GUI child (the renderer burns CPU as long as its window is open: under load a
        # child costs 10-20 s of CPU, most of it Mesa's): the smoke run checks that one runs
        a.envs, a.seconds, a.steps, a.repeats = ["sfm_envs/Wander-v0"], 0.2, 6, 1
        a.settings = ["new"]
        if shutil.which("Xvfb") is None:
            print("gui_frame_rate --smoke: Xvfb not found on PATH, nothing run (SKIP)")
            return
    env_ids = a.envs or list(sfm_envs.ENV_IDS)
    xvfb, display = _start_xvfb()
    runs: dict[str, dict[str, list[dict[str, float]]]] = {}
    cap = Capture.start()
    try:
        print(f"PyBullet GUI under Xvfb {display} (Mesa llvmpipe): free loop {a.seconds:g} s, "
              f"teleop loop {a.steps} steps; load average {os.getloadavg()[0]:.1f}")
        print(f"{'environment':<24} {'setting':<8} {'free steps/s':>12} "
              f"{'teleop steps/s':>14} {'steady':>7} {'control Hz':>10} {'render fps':>10}")
        for _ in range(a.repeats):
            for env_id in env_ids:
                for setting in a.settings:
                    r = measure(env_id, setting, a.seconds, a.steps, display)
                    runs.setdefault(env_id, {}).setdefault(setting, []).append(r)
                    print(f"{env_id:<24} {setting:<8} {r['free']:12.1f} {r['teleop']:14.1f} "
                          f"{r['steady']:7.1f} {r['target']:10.0f} {r['fps']:10.1f}", flush=True)
        summary = {e: {s: {k: {"median": statistics.median(r[k] for r in rs),
                               "min": min(r[k] for r in rs), "max": max(r[k] for r in rs)}
                           for k in ("free", "teleop", "steady", "fps")}
                       for s, rs in by.items()} for e, by in runs.items()}
        print(f"\nmedian (min-max) over {a.repeats} runs: render fps, free steps/s")
        for e, by in summary.items():
            print(f"{e:<24} " + "; ".join(
                f"{s} {v['fps']['median']:.1f} fps ({v['fps']['min']:.1f}-{v['fps']['max']:.1f}),"
                f" {v['free']['median']:.1f} steps/s" for s, v in by.items()))
    finally:
        text = cap.stop()
        xvfb.terminate()
        xvfb.wait(timeout=10)
    save_result("gui_frame_rate", {"arguments": vars(a), "runs": runs, "summary": summary,
                                   "stdout": text}, DEPENDS_ON, a)


if __name__ == "__main__":
    main()

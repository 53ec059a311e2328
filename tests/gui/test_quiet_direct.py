"""PyBullet's C library says nothing on stdout/stderr in DIRECT mode (a real subprocess)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import gymnasium as gym
    import sfm_envs
    for env_id in sfm_envs.ENV_IDS:
        env = gym.make(env_id)
        env.reset(seed=0)
        for _ in range(3):
            env.step(env.action_space.sample())
        env.reset(seed=1)
        env.close()
        print("ok", env_id, flush=True)
    import pybullet
    print("after", pybullet.isNumpyEnabled() in (0, 1))
""")


def test_direct_mode_prints_nothing_of_pybullet():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout + proc.stderr
    assert "argv[0]" not in out and "pybullet build time" not in out.lower(), out
    # our own output still reaches stdout, in order, after the descriptors were restored
    import sfm_envs

    assert proc.stdout.split() == [w for e in sfm_envs.ENV_IDS for w in ("ok", e)] + [
        "after", "True"]
    assert proc.stderr == ""

"""The simulator state stored per step (info ``sim_state``): capture and restore.

For every body that can move (base mass > 0, or a revolute/prismatic joint), in PyBullet body
order: base position (3, m, world), base quaternion (4, x y z w), base linear (3, m/s) and
angular (3, rad/s) velocity, then the positions (rad or m) and velocities of its movable
joints. Static bodies (walls, the PUMA's table) are placed by ``reset(seed, options)`` and not
stored.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet

_MOVABLE_JOINTS = (pybullet.JOINT_REVOLUTE, pybullet.JOINT_PRISMATIC)


@dataclass(frozen=True)
class BodyLayout:
    """One body in :func:`world_state`: its id and its movable joint indices."""

    body: int
    joints: tuple[int, ...]

    @property
    def size(self) -> int:
        """Entries of this body in the state vector: 13 + 2 per movable joint."""
        return 13 + 2 * len(self.joints)


def world_layout(client: Any) -> tuple[BodyLayout, ...]:
    """The bodies of a PyBullet world that can move (base mass > 0 or movable joints)."""
    out = []
    for i in range(client.getNumBodies()):
        body = client.getBodyUniqueId(i)
        joints = tuple(j for j in range(client.getNumJoints(body))
                       if client.getJointInfo(body, j)[2] in _MOVABLE_JOINTS)
        if joints or client.getDynamicsInfo(body, -1)[0] > 0:
            out.append(BodyLayout(int(body), joints))
    return tuple(out)


def world_state(client: Any, layout: Sequence[BodyLayout] | None = None) -> np.ndarray:
    """The state vector ``float64 (d,)`` of the movable bodies (module docstring for the order)."""
    layout = world_layout(client) if layout is None else layout
    parts: list[float] = []
    for b in layout:
        pos, quat = client.getBasePositionAndOrientation(b.body)
        lin, ang = client.getBaseVelocity(b.body)
        parts.extend(pos)
        parts.extend(quat)
        parts.extend(lin)
        parts.extend(ang)
        if b.joints:
            states = client.getJointStates(b.body, list(b.joints))
            parts.extend(s[0] for s in states)
            parts.extend(s[1] for s in states)
    return np.array(parts, dtype=np.float64)


def set_world_state(client: Any, state: np.ndarray,
                    layout: Sequence[BodyLayout] | None = None) -> None:
    """Put the movable bodies into ``state`` (from :func:`world_state` on the same world)."""
    layout = world_layout(client) if layout is None else layout
    state = np.asarray(state, dtype=np.float64)
    need = sum(b.size for b in layout)
    if state.shape != (need,):
        raise ValueError(
            f"simulator state has shape {state.shape}; this world's movable bodies need "
            f"({need},). Was the environment reset with the episode's seed and options?"
        )
    i = 0
    for b in layout:
        s = state[i:i + b.size].tolist()
        i += b.size
        client.resetBasePositionAndOrientation(b.body, s[0:3], s[3:7])
        client.resetBaseVelocity(b.body, s[7:10], s[10:13])
        n = len(b.joints)
        for k, j in enumerate(b.joints):
            client.resetJointState(b.body, j, s[13 + k], s[13 + n + k])


def env_client(env: gym.Env) -> Any:
    """The PyBullet client of an sfm_envs environment (``env.unwrapped.sim.client``)."""
    sim = getattr(env.unwrapped, "sim", None)
    client = getattr(sim, "client", None)
    if client is None:
        raise ValueError(
            f"{env.unwrapped!r} has no connected sfm_envs Simulation (env.unwrapped.sim.client); "
            "recording needs it for the per-step simulator state."
        )
    return client

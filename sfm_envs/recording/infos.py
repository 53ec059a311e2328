"""Per-step infos with a fixed structure: the env's own keys plus ``label`` and ``sim_state``.

Every value is converted to a NumPy scalar or array and its key set, dtype and shape are
checked against the episode's first info (and, shapes aside, the dataset's first info), so a
dataset never holds ragged infos.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.recording.common import LABEL_KEY, STATE_KEY
from sfm_envs.recording.state import BodyLayout, env_client, world_layout, world_state

Signature = dict[str, tuple[str, tuple[int, ...]]]


def normalise(value: Any, key: str) -> Any:
    """A NumPy scalar/array (or str, or dict of those) for an info value."""
    if isinstance(value, dict):
        return {str(k): normalise(v, f"{key}.{k}") for k, v in value.items()}
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (int, np.integer)):
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    if isinstance(value, (np.ndarray, list, tuple)):
        arr = np.array(value)
        if arr.dtype == object:
            raise ValueError(f"info[{key!r}] = {value!r} is not a numeric array; cannot store it.")
        return arr
    raise ValueError(
        f"info[{key!r}] = {value!r} ({type(value).__name__}) cannot be stored in a Minari "
        "dataset; infos must hold numbers, bools, strings, arrays or dicts of those (no None)."
    )


def signature(info: dict[str, Any], prefix: str = "") -> Signature:
    """``{dotted key: (dtype, shape)}`` of a normalised info."""
    out: Signature = {}
    for k, v in info.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(signature(v, name + "."))
        elif isinstance(v, str):
            out[name] = ("str", ())
        else:
            out[name] = (str(np.asarray(v).dtype), tuple(np.shape(v)))
    return out


def check_signature(sig: Signature, ref: Signature | None, what: str) -> None:
    """Raise ``ValueError`` naming the missing, new and changed keys if ``sig != ref``."""
    if ref is None or sig == ref:
        return
    missing = sorted(set(ref) - set(sig))
    extra = sorted(set(sig) - set(ref))
    changed = sorted(k for k in set(sig) & set(ref) if sig[k] != ref[k])
    raise ValueError(
        f"info structure changed against {what}: missing {missing}, new {extra}, changed "
        f"{[(k, ref[k], sig[k]) for k in changed]} (dtype, shape). Minari needs infos with a "
        "fixed structure; make the environment return the same keys every step."
    )


class RecordingContext:
    """What the step callback needs from the recorder: the device's label, the state layout."""

    def __init__(self) -> None:
        self.label = ""
        self.layout: tuple[BodyLayout, ...] = ()
        self.dataset_signature: Signature | None = None
        self.episode_signature: Signature | None = None


def make_step_callback(ctx: RecordingContext) -> type:
    """A Minari ``StepDataCallback`` class adding ``label`` and ``sim_state`` to every info."""
    from minari import StepDataCallback

    class SfmStepDataCallback(StepDataCallback):
        """Adds ``label`` and ``sim_state`` and enforces a fixed info structure."""

        def __call__(self, env: gym.Env, obs: Any, info: dict[str, Any],
                     action: Any = None, rew: Any = None, terminated: Any = None,
                     truncated: Any = None) -> Any:
            data = super().__call__(env=env, obs=obs, info=info, action=action, rew=rew,
                                    terminated=terminated, truncated=truncated)
            client = env_client(env)
            reset = action is None
            if reset:  # the world may have been rebuilt (a new arena)
                ctx.layout = world_layout(client)
            full = {k: normalise(v, k) for k, v in info.items()}
            for key in (LABEL_KEY, STATE_KEY):
                if key in full:
                    raise ValueError(f"the environment's info already has a {key!r} key; the "
                                     "recorder reserves it.")
            full[LABEL_KEY] = "" if reset else str(ctx.label)
            full[STATE_KEY] = world_state(client, ctx.layout)
            sig = signature(full)
            if reset:
                ctx.episode_signature = sig
            check_signature(sig, ctx.episode_signature, "this episode's first info")
            shapeless = {k: (d, s) for k, (d, s) in sig.items() if k != STATE_KEY}
            if ctx.dataset_signature is None:
                ctx.dataset_signature = shapeless
            check_signature(shapeless, ctx.dataset_signature, "the dataset's first info")
            data["info"] = full
            return data

    return SfmStepDataCallback

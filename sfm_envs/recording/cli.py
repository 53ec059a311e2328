"""The command lines ``sfm-record`` and ``sfm-replay``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from sfm_envs.parallel import RayUnavailable, add_engine_arguments
from sfm_envs.recording.common import DatasetError
from sfm_envs.recording.record import RecordingInterrupted, record
from sfm_envs.recording.recover import recover
from sfm_envs.recording.replay import replay
from sfm_envs.teleop.takeover import load_policy


def _json_arg(text: str | None, what: str) -> dict[str, Any] | None:
    if text is None:
        return None
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise SystemExit(f"{what}: not valid JSON ({exc}): {text!r}") from exc
    if not isinstance(value, dict):
        raise SystemExit(f"{what}: expected a JSON object, got {text!r}")
    return value


def record_main(argv: Sequence[str] | None = None) -> int:
    """``sfm-record ENV_ID --task TASK --device scripted --episodes N --dataset-id ID ...``,
    or ``sfm-record --recover [--dataset-id ID] [--run RUN_ID] [--data-path DIR]``."""
    p = argparse.ArgumentParser(
        prog="sfm-record",
        description="Record demonstrations of an sfm_envs environment as a Minari dataset. "
                    "Every completed episode is on disk at once; --recover turns what a killed "
                    "run left into a dataset.",
    )
    p.add_argument("env_id", nargs="?", help="e.g. sfm_envs/PumaWrist-v0")
    p.add_argument("--task", default=None, help="task (env kwarg and operator), e.g. calibrate")
    p.add_argument("--device", default="scripted", choices=("scripted", "keyboard", "gamepad"))
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--policy", default=None,
                   help="a policy file (e.g. skills.json from sfm-skills extract) that drives; "
                        "the device takes over to correct it (keyboard: while a drive key is "
                        "held; gamepad: while button 1 is held; scripted: by its rules)")
    p.add_argument("--policy-loader", default=None, metavar="MODULE:FUNCTION",
                   help="function(path, env) -> policy that loads --policy (default: the "
                        "toolkit's, sfm_toolkit.corrections:load_policy)")
    p.add_argument("--dataset-id", default=None,
                   help="e.g. sfm/puma-calibrate/scripted-v0 (with --recover: only the runs "
                        "that recorded this id)")
    p.add_argument("--seed", type=int, default=0, help="episode k is reset with seed + k")
    p.add_argument("--data-path", default=None,
                   help="datasets root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--realtime", action="store_true",
                   help="pace at the control rate (default for keyboard/gamepad)")
    p.add_argument("--max-episode-steps", type=int, default=None, help="episode length limit")
    p.add_argument("--env-kwargs", default=None, help="JSON object of extra gym.make kwargs")
    p.add_argument("--options", default=None, help="JSON object of reset options")
    p.add_argument("--stochastic", action="store_true",
                   help="scripted operator with its white command noise (deterministic=False)")
    p.add_argument("--operator-style", type=int, default=None, metavar="SEED",
                   help="with --device scripted on Wander-v0: the teacher in the operator style "
                        "drawn with this seed (sfm_envs.operators.wander.WanderStyle.draw; kept "
                        "in the dataset's description); default: the teacher as it is")
    p.add_argument("--keep-partial", action="store_true",
                   help="on Ctrl-C keep the interrupted episode too (marked truncated)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress (a bar on a terminal, else one line per episode)")
    p.add_argument("--recover", action="store_true",
                   help="turn the episodes left by interrupted (killed) runs into datasets")
    p.add_argument("--run", default=None, help="with --recover: only this run id")
    add_engine_arguments(p)
    a = p.parse_args(argv)
    if a.recover:
        if a.env_id is not None:
            p.error("--recover takes no ENV_ID (it recovers what earlier runs recorded)")
        try:
            recover(data_path=a.data_path, dataset_id=a.dataset_id, run_id=a.run)
        except (DatasetError, ValueError, RuntimeError, OSError) as exc:
            print(f"sfm-record: error: {exc}", file=sys.stderr)
            return 2
        return 0
    if a.env_id is None or a.dataset_id is None:
        p.error("the following arguments are required: "
                + ", ".join(n for n, v in (("env_id", a.env_id), ("--dataset-id", a.dataset_id))
                            if v is None))
    device: Any = a.device
    description = None
    if a.operator_style is not None:
        if a.device != "scripted":
            p.error("--operator-style is a scripted operator's style: use --device scripted")
        if a.workers > 1 or a.ray is not None:
            p.error("--operator-style records on one worker for now: drop --workers/--ray")
        device, description = _styled_teacher(a)
    try:
        policy = None if a.policy is None else load_policy(
            a.policy, **({} if a.policy_loader is None else {"loader": a.policy_loader}))
        record(a.env_id, a.dataset_id, task=a.task, device=device, episodes=a.episodes,
               seed=a.seed, data_path=a.data_path, overwrite=a.overwrite,
               realtime=True if (a.realtime or a.device != "scripted") else False,
               env_kwargs=_json_arg(a.env_kwargs, "--env-kwargs"),
               max_episode_steps=a.max_episode_steps,
               options=_json_arg(a.options, "--options"), stochastic=a.stochastic,
               progress=not a.no_progress, keep_partial=a.keep_partial,
               description=description, policy=policy, workers=a.workers, ray=a.ray)
    except RecordingInterrupted as exc:
        cause = exc.__cause__
        if isinstance(cause, KeyboardInterrupt):
            return 130
        import traceback

        traceback.print_exception(cause, file=sys.stderr)
        print(f"sfm-record: recording failed: {type(cause).__name__}: {cause} (completed "
              "episodes were kept, see above)", file=sys.stderr)
        return 1
    except (DatasetError, ValueError, TypeError, ImportError, RuntimeError,
            RayUnavailable) as exc:
        print(f"sfm-record: error: {exc}", file=sys.stderr)
        return 2
    return 0


#: the dataset description's marker before the operator style's JSON
STYLE_MARKER = "operator style "


def _styled_teacher(a: argparse.Namespace) -> tuple[Any, str]:
    """The scripted device driving the Wander teacher in style ``a.operator_style`` (seeded
    like ``--device scripted``) and the dataset description naming the style."""
    from sfm_envs.operators import WanderStyle, make_operator
    from sfm_envs.teleop import ScriptedDevice

    style = WanderStyle.draw(a.operator_style)

    def make(env: Any) -> ScriptedDevice:
        op = make_operator(env, a.task, seed=a.seed, style=style)
        return ScriptedDevice(env, task=a.task, deterministic=not a.stochastic, operator=op)

    text = (f"scripted demonstration(s) of {a.env_id} task {a.task!r}, first seed {a.seed}; "
            f"{STYLE_MARKER}{json.dumps(style.as_dict(), sort_keys=True)}")
    return make, text


def operator_style(description: str | None) -> dict[str, Any] | None:
    """The operator style recorded by ``sfm-record --operator-style`` in a dataset's
    description (``None``: none recorded)."""
    if not description or STYLE_MARKER not in description:
        return None
    return json.loads(description.split(STYLE_MARKER, 1)[1])


def replay_main(argv: Sequence[str] | None = None) -> int:
    """``sfm-replay DATASET_ID [--episode K] [--render human|rgb_array] [--video out.mp4]``."""
    p = argparse.ArgumentParser(
        prog="sfm-replay",
        description="Re-execute a recorded dataset's actions and report the deviation from the "
                    "recorded observations (exactly 0 in DIRECT mode); also replay from the "
                    "stored simulator states.",
    )
    p.add_argument("dataset_id")
    p.add_argument("--episode", type=int, action="append", default=None,
                   help="episode index (repeatable; default: all)")
    p.add_argument("--render", choices=("human", "rgb_array"), default=None)
    p.add_argument("--video", default=None,
                   help="out.gif, a directory for PNG frames, or out.mp4")
    p.add_argument("--data-path", default=None)
    p.add_argument("--no-state-restore", action="store_true",
                   help="skip the state-restore replay")
    warm = p.add_mutually_exclusive_group()
    warm.add_argument("--warm-up", dest="warm_up", action="store_true", default=False,
                      help="first replay the episodes before the first requested one, "
                           "unreported (for an environment whose reset depends on its past)")
    warm.add_argument("--no-warm-up", dest="warm_up", action="store_false",
                      help="replay only the requested episodes (the default)")
    p.add_argument("--video-stride", type=int, default=None,
                   help="keep every n-th frame (default 1; GIFs thinned to <= 1000 frames)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        report = replay(a.dataset_id, episodes=a.episode, render=a.render, video=a.video,
                        data_path=a.data_path, state_restore=not a.no_state_restore,
                        warm_up=a.warm_up, progress=not a.no_progress,
                        video_stride=a.video_stride)
    except (DatasetError, ValueError, RuntimeError) as exc:
        print(f"sfm-replay: error: {exc}", file=sys.stderr)
        return 2
    print(report.describe(), flush=True)
    if not report.exact:
        print("sfm-replay: the replay did not reproduce the recording exactly", file=sys.stderr)
        return 1
    return 0

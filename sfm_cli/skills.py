"""``sfm-skills``: extract, recognise and replay sensorimotor primitives from recorded datasets.

::

    sfm-skills extract DATASET_ID [DATASET_ID ...] -o skills.json [--obs-keys K1,K2]
               [--lags auto|D|D1,D2,...] [--use-labels|--no-use-labels] [--no-defaults]
               [--overwrite] [--data-path DIR]
               [--fit tls|ls] [--ridge LAMBDA] [--rank R|full] [--gate-keys K1,trace:K2,...]
               [--hinges KEY:K1,K2,...[;KEY:...]] [--traces KEY:T1,T2,...[;KEY:...]]
               [--minima KEY:I1,I2,...[;KEY:...]] [--action-envelope Q] [--gate-durations F]
               [--split-modes S] [--reaction-delay D|auto]
               [--correction-steps operator|approved|all]
    sfm-skills recognize DATASET_ID skills.json [--data-path DIR]
    sfm-skills replay ENV_ID skills.json [--episodes N] [--seed S] [--render human|rgb_array]
               [--video out.gif] [--env-kwargs JSON]

``extract`` fits primitives ``a = K s + b`` on the datasets' observations ``--obs-keys`` and
actions. Every option not given takes the default of the environment the datasets were recorded in
(``sfm_toolkit.skills.skill_defaults``: PumaWrist-v0 per task, Wander-v0, FingerPress-v0), printed
first ("defaults for ENV ..."); ``--no-defaults`` uses none (TLS on ``--obs-keys``, delay estimated,
unsupervised). The fit is unsupervised (``primordial.SkillExtractor``: the number of primitives and
their switches from the data) or, with ``--use-labels``, one primitive per recorded operator label
(``SkillExtractor.fit(..., labels=...)``; steps without a label are left out), named after it.
``--lags auto`` estimates the operator's reaction delay. ``--hinges ranges:0.15,0.3,0.6`` replaces a
key's values by hinge features ``max(0, k - v) / k`` at those knots (the key's units), ``--traces
bump:10,40`` appends exponential traces with those time constants (steps; a key outside
``--obs-keys`` is traced for the gate only), ``--minima ranges:14,15,0,1,2`` adds the minimum over
those components to the key's values (hinged with them: the nearest range ahead, which a linear map
of the single rays cannot form); each repeatable or ``;``-separated. ``--fit ls`` fits each
primitive by ridge least squares (``--ridge``, default 1e-3) instead of TLS; ``--rank`` fixes the
TLS rank; ``--gate-keys`` the keys the gate reads (``trace:KEY`` for a key's traces, ``min:KEY``
for its minima);
``--action-envelope 0.01`` keeps each primitive's actions within the 1-99 % quantiles of its
demonstrated ones along their principal axes; ``--gate-durations 1`` makes the gate hand a primitive
over to its demonstrated successor once it has run as long as its longest demonstrated run (1.5:
half as long again); ``--split-modes 8`` fits one primitive per way of a label whose runs
act more than 8 within-run standard deviations apart (a turn to the left and one to the
right: :mod:`primordial.modes`); ``--reaction-delay auto`` pairs each observation with the
action its operator took ``d`` steps later (``d`` estimated per dataset: each dataset's operator
its own reaction time; :mod:`primordial.reaction`), so the skill acts without the operator's
reaction time. It prints the feature map, the fit and the primitives (rank =
excited sensor directions, steps, residual) and writes the library JSON.
A dataset recorded with ``sfm-record --policy`` (an operator taking over from a policy: actor
flags) is a corrections dataset: only its steps that ``--correction-steps`` keeps count
(``operator``, the default; ``approved``; ``all``: :mod:`sfm_toolkit.corrections`), so
``sfm-skills extract DEMO CORRECTIONS... -o skills.json`` learns from both.
``recognize`` segments every episode of a dataset and compares with the recorded labels.
``replay`` runs the library's gate policy on random starts of an environment (by default with
the settings the datasets were recorded with, e.g. the task) and prints the success rate (on
``sfm_envs/Wander-v0``, which has no success, its coverage, collision, stall and jam metrics).
Bad input ends with a one-line error on stderr saying what to do, and exit code 2.
The work is done by :mod:`sfm_toolkit.skills`. See ``docs/skills.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sfm_cli.errors import run_reporting_errors
from sfm_envs.parallel import add_engine_arguments

__all__ = ["main", "build_parser", "CLIError"]

PROG = "sfm-skills"


class CLIError(ValueError):
    """Bad command-line input; the message says how to fix it."""


def _lags(text: str) -> int | list[int] | str:
    if text == "auto":
        return "auto"
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--lags {text!r}: use 'auto', a delay in steps (4) or a comma list (0,4)") from None
    if any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"--lags {text!r}: delays are >= 0 steps")
    return values[0] if len(values) == 1 else values


def _key_values(option: str, example: str, convert: Any = float, groups: bool = False) -> Any:
    """Parser of ``KEY:V1,V2[;KEY:...]`` -> ``{KEY: [V1, V2]}`` for ``option`` (values through
    ``convert``); with ``groups`` a key given again is another group: ``{KEY: [[V1, V2], ...]}``
    (``--minima``'s component indices)."""
    form = "KEY:I1,I2,... (component indices, e.g." if groups else "KEY:V1,V2,... (e.g."
    more = "more groups" if groups else "several keys"

    def parse(text: str) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {}
        for part in (p.strip() for p in text.split(";")):
            if not part:
                continue
            key, sep, values = part.partition(":")
            try:
                nums = [convert(v) for v in values.split(",")] if sep and values else None
            except ValueError:
                nums = None
            if not key or nums is None:
                raise argparse.ArgumentTypeError(
                    f"{option} {text!r}: use {form} {option} {example}); {more} ';'-separated "
                    "or the option repeated")
            if groups:
                out.setdefault(key, []).append(nums)
                continue
            if key in out:
                raise argparse.ArgumentTypeError(f"{option} {text!r}: {key!r} given twice")
            out[key] = nums
        if not out:
            raise argparse.ArgumentTypeError(f"{option} is empty; e.g. {option} {example}")
        return out

    return parse


def _rank(text: str) -> int | str:
    if text == "full":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--rank {text!r}: use an int (the TLS rank) or 'full'") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("extract", help="primitives from recorded datasets -> JSON library")
    ex.add_argument("datasets", nargs="+", metavar="DATASET_ID")
    ex.add_argument("-o", "--output", type=Path, required=True, help="library JSON to write")
    ex.add_argument("--obs-keys", default=None,
                    help="comma list of observation keys (default: the environment's, e.g. "
                         "gauges on the PUMA)")
    ex.add_argument("--lags", type=_lags, default=None,
                    help="'auto' (estimate the reaction delay), a delay D, or a list D1,D2 "
                         "(default: the environment's)")
    ex.add_argument("--use-labels", action=argparse.BooleanOptionalAction, default=None,
                    help="one primitive per recorded operator label (supervised; steps "
                         "without a label are left out), or --no-use-labels: unsupervised "
                         "(default: the environment's)")
    ex.add_argument("--no-defaults", action="store_true",
                    help="no environment defaults: TLS on --obs-keys (required), delay "
                         "estimated, unsupervised, unless given")
    ex.add_argument("--overwrite", action="store_true", help="replace an existing output")
    ex.add_argument("--data-path", type=Path, default=None, help="datasets root")
    ex.add_argument("--fit", choices=("tls", "ls"), default=None,
                    help="each primitive's fit: tls (total least squares) or ls (ridge least "
                         "squares: exact features such as simulated ranges; default: the "
                         "environment's, else tls)")
    ex.add_argument("--ridge", type=float, default=None,
                    help="ridge penalty of --fit ls per step, on gains in units of each "
                         "feature's range (default 1e-3; 0 = plain least squares)")
    ex.add_argument("--rank", type=_rank, default=None,
                    help="TLS rank of every primitive: an int or 'full' (default: the "
                         "singular-value gap)")
    ex.add_argument("--gate-keys", default=None,
                    help="comma list of what the gate reads: observation keys, trace:KEY "
                         "(its traces) and min:KEY (its minima) (default: every feature)")
    ex.add_argument("--hinges", action="append", type=_key_values("--hinges", "ranges:0.15,0.3"),
                    default=None, metavar="KEY:K1,K2",
                    help="hinge features of a key at these knots (its own units), e.g. "
                         "ranges:0.15,0.3,0.6; repeatable or ';'-separated")
    ex.add_argument("--traces", action="append", type=_key_values("--traces", "bump:10,40"),
                    default=None, metavar="KEY:T1,T2",
                    help="exponential traces of a key with these time constants (steps), e.g. "
                         "bump:10,40; a key outside --obs-keys is for the gate only")
    ex.add_argument("--minima", action="append", default=None,
                    type=_key_values("--minima", "ranges:14,15,0,1,2", int, groups=True),
                    metavar="KEY:I1,I2",
                    help="the minimum over these components of a key joins its values (hinged "
                         "with them), e.g. ranges:14,15,0,1,2 (the nearest range ahead); "
                         "repeatable or ';'-separated, one group each")
    ex.add_argument("--action-envelope", type=float, default=None, metavar="Q",
                    help="act within the Q..1-Q quantiles of each primitive's demonstrated "
                         "actions along their principal axes, e.g. 0.01 (default: no bound)")
    ex.add_argument("--gate-durations", type=float, default=None, metavar="F",
                    help="the gate hands a primitive over once it has run F times its longest "
                         "demonstrated run, e.g. 1 (default: no limit)")
    ex.add_argument("--split-modes", type=float, default=None, metavar="S",
                    help="one primitive per way of a label whose runs act more than S "
                         "within-run standard deviations apart, e.g. 8 (a turn either way; "
                         "default: one per label)")
    ex.add_argument("--reaction-delay", type=_reaction_delay, default=None, metavar="D|auto",
                    help="pair each observation with the labelled action taken D steps later "
                         "(auto: estimated per dataset), so the skill acts without its "
                         "operator's reaction time (default: as recorded)")
    ex.add_argument("--correction-steps", choices=("operator", "approved", "all"),
                    default="operator",
                    help="of a corrections dataset (sfm-record --policy: actor flags), the "
                         "steps that count: the operator's (default), those plus the policy's "
                         "it let pass, or all (sfm_toolkit.corrections)")
    rec = sub.add_parser("recognize", help="segment a dataset with a library")
    rec.add_argument("dataset", metavar="DATASET_ID")
    rec.add_argument("library", type=Path, metavar="SKILLS_JSON")
    rec.add_argument("--data-path", type=Path, default=None, help="datasets root")
    rep = sub.add_parser("replay", help="run a library's policy in an environment")
    rep.add_argument("env_id", metavar="ENV_ID")
    rep.add_argument("library", type=Path, metavar="SKILLS_JSON")
    rep.add_argument("--episodes", type=int, default=10)
    rep.add_argument("--seed", type=int, default=1000, help="seed of the first random start")
    rep.add_argument("--render", choices=("human", "rgb_array"), default=None)
    rep.add_argument("--video", type=Path, default=None,
                     help="write the frames: out.gif, out.mp4 or a directory for PNGs")
    rep.add_argument("--env-kwargs", default=None,
                     help='JSON env settings over the recorded ones, e.g. \'{"surface": "wall"}\'')
    add_engine_arguments(rep)
    return parser


def _reaction_delay(text: str) -> int | str:
    """``--reaction-delay``: ``auto`` or a number of steps ``>= 0``."""
    if text == "auto":
        return text
    try:
        d = int(text)
    except ValueError:
        d = -1
    if d < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give a delay in steps (an int >= 0) or "
                                         "auto")
    return d


def _extract_options(args: argparse.Namespace, fit: str) -> dict[str, Any]:
    """The ``SkillExtractor`` options given on the command line (``fit``: the effective fit)."""
    options: dict[str, Any] = {} if args.fit is None else {"fit": args.fit}
    if args.ridge is not None:
        if fit != "ls":
            raise CLIError(f"--ridge {args.ridge:g} applies to --fit ls only; add --fit ls or "
                           "drop --ridge.")
        options["ridge"] = args.ridge
    if args.rank is not None:
        if fit != "tls":
            raise CLIError("--rank is the TLS rank; it does not apply to --fit ls: drop it "
                           "(or add --fit tls).")
        options["rank"] = args.rank
    if args.gate_keys is not None:
        gate = [k for k in args.gate_keys.split(",") if k]
        if not gate:
            raise CLIError("--gate-keys is empty; e.g. --gate-keys bump,trace:stalled.")
        options["gate_keys"] = gate
    if args.action_envelope is not None:
        options["action_envelope"] = args.action_envelope
    if args.gate_durations is not None:
        options["gate_durations"] = args.gate_durations
    if args.split_modes is not None:
        options["split_modes"] = args.split_modes
    if args.reaction_delay is not None:
        options["reaction_delay"] = args.reaction_delay
    for name in ("hinges", "traces"):
        merged: dict[str, list[float]] = {}
        for part in getattr(args, name) or []:
            twice = sorted(set(part) & set(merged))
            if twice:
                raise CLIError(f"--{name} gives {twice} more than once; give each key once.")
            merged.update(part)
        if merged:
            options[name] = merged
    groups: dict[str, list[list[int]]] = {}
    for part in args.minima or []:
        for key, gs in part.items():
            groups.setdefault(key, []).extend(gs)
    if groups:
        options["minima"] = groups
    return options


def _extract(args: argparse.Namespace) -> None:
    from sfm_toolkit.skills import extract, skill_defaults

    out: Path = args.output
    if out.exists() and not args.overwrite:
        raise CLIError(f"{out} exists; pass --overwrite to replace it or choose another -o.")
    if out.suffix != ".json":
        raise CLIError(f"-o {out}: the library is JSON; name it e.g. skills.json.")
    keys = None
    if args.obs_keys is not None:
        keys = [k for k in args.obs_keys.split(",") if k]
        if not keys:
            raise CLIError("--obs-keys is empty; give observation keys, e.g. --obs-keys "
                           "gauges.")
    defaults = False if args.no_defaults else skill_defaults(args.datasets, args.data_path)
    if defaults is None and keys is None:
        raise CLIError(f"no skill defaults for the environment of {args.datasets} (see "
                       "docs/skills.md, 'Defaults per environment'); give --obs-keys and the "
                       "other options.")
    if args.no_defaults and keys is None:
        raise CLIError("--no-defaults needs --obs-keys (e.g. --obs-keys gauges).")
    fit = args.fit or (defaults.extractor.get("fit") if defaults else None) or "tls"
    result = extract(args.datasets, obs_keys=keys, lags=args.lags, use_labels=args.use_labels,
                     data_path=args.data_path, defaults=defaults or False,
                     correction_steps=args.correction_steps, **_extract_options(args, fit))
    print(result.summary())
    try:
        result.library.save(out)
    except OSError as exc:
        raise CLIError(f"cannot write {out}: {exc.strerror or exc}; check the directory.") from exc
    print(f"wrote {out}")


def _recognize(args: argparse.Namespace) -> None:
    from sfm_toolkit.skills import recognize

    print(recognize(args.dataset, args.library, data_path=args.data_path).summary())


def _replay(args: argparse.Namespace) -> int:
    from sfm_toolkit.skills import replay_report

    if args.episodes < 1:
        raise CLIError(f"--episodes {args.episodes}: replay at least 1 episode.")
    kwargs = None
    if args.env_kwargs:
        try:
            kwargs = json.loads(args.env_kwargs)
        except json.JSONDecodeError as exc:
            raise CLIError(f"--env-kwargs is not valid JSON ({exc}); e.g. "
                           "'{\"surface\": \"wall\"}'.") from exc
        if not isinstance(kwargs, dict):
            raise CLIError("--env-kwargs must be a JSON object of env settings.")
    print(replay_report(args.env_id, args.library, episodes=args.episodes, seed=args.seed,
                        env_kwargs=kwargs, render_mode=args.render, video=args.video,
                        workers=args.workers, ray=args.ray))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sfm-skills``; returns the exit code (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)
    commands = {"extract": _extract, "recognize": _recognize, "replay": _replay}
    return run_reporting_errors(PROG, lambda: commands[args.command](args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

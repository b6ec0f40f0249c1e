"""`sipose eval`: score every available method on BVH files never seen, under the paper's conditions.

    sipose eval --bvh PATH [PATH ...] [--condition ideal|noise5|noise15|stereo|dropout]...
                [--methods NAME ...] [--seconds-per-file S] [--seed N] [--rig oak-d|zed2]
                [--imu-mode model|pod_sim] --report FILE.json

Writes the JSON report (edge.eval.harness) and prints the same numbers as a table on stdout; the
progress bar goes to stderr.
"""

from __future__ import annotations

import argparse
import warnings

from edge.cli import EXIT_OK, CliError


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from edge.synth.conditions import CONDITION_NAMES
    from edge.synth.imu import MODES as IMU_MODES  # not edge.eval.synthesis: light imports for --help
    from edge.synth.stereo import RIGS

    p = groups.add_parser("eval", help="evaluate methods on BVH files with synthesised sensors")
    p.add_argument("--bvh", nargs="+", required=True, metavar="PATH", help="BVH files or folders (recursive)")
    p.add_argument(
        "--condition",
        action="append",
        choices=CONDITION_NAMES,
        default=None,
        help="a condition to run (repeatable; default: all of them)",
    )
    p.add_argument("--methods", nargs="+", default=None, metavar="NAME", help="methods to run (default: all)")
    p.add_argument("--seconds-per-file", type=float, default=None, metavar="S", help="use only the first S s")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor synthesis (default 0)")
    p.add_argument("--rig", choices=sorted(RIGS), default="oak-d", help="stereo rig preset (default oak-d)")
    p.add_argument(
        "--imu-mode", choices=IMU_MODES, default="model", help="IMU synthesis mode (default model)"
    )
    p.add_argument("--report", required=True, metavar="FILE.json", help="where to write the JSON report")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_eval)


def cmd_eval(args: argparse.Namespace) -> int:
    from edge.errors import SiposeError
    from edge.eval.harness import EvalSettings, evaluate, format_table, write_report
    from edge.eval.synthesis import SynthSettings
    from edge.synth.conditions import CONDITION_NAMES

    try:
        settings = EvalSettings(
            conditions=tuple(args.condition) if args.condition else CONDITION_NAMES,
            methods=tuple(args.methods) if args.methods else None,
            seconds_per_file=args.seconds_per_file,
            seed=args.seed,
            synth=SynthSettings(rig=args.rig, imu_mode=args.imu_mode),
        )
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = _show_warning
            report = evaluate(args.bvh, settings, progress=not args.no_progress)
    except SiposeError as exc:
        raise CliError(str(exc)) from None
    write_report(report, args.report)
    print(format_table(report))
    print(f"report: {args.report}")
    return EXIT_OK


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:  # type: ignore[no-untyped-def]
    import sys

    print(f"sipose: warning: {message}", file=sys.stderr)

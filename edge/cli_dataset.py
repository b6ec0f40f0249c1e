"""`sipose dataset build`: the training set, one .npz of synthetic sensor data per BVH file (models.dataset).

    sipose dataset build --mocap DIR --out DIR [--seed N] [--conditions C ...] [--rig oak-d|zed2]
                         [--imu-mode model|pod_sim] [--workers 1]

Deterministic for a seed and incremental: files whose input and config are unchanged are not rebuilt.
The training code lives in `models/`; this module only parses the command line and imports it lazily.
"""

from __future__ import annotations

import argparse
import time

from edge.cli import EXIT_OK, CliError


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from edge.synth.conditions import CONDITION_NAMES
    from edge.synth.imu import MODES as IMU_MODES  # not edge.eval.synthesis: light imports for --help
    from edge.synth.stereo import RIGS

    dataset = groups.add_parser("dataset", help="build the training set from mocap")
    commands = dataset.add_subparsers(dest="command", metavar="SUBCOMMAND")
    commands.required = True
    p = commands.add_parser("build", help="synthesise IMU, keypoints and contact labels for every BVH")
    p.add_argument("--mocap", required=True, metavar="DIR", help="folder of .bvh / .bvh.gz files (recursive)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (npz files + index.json)")
    p.add_argument("--seed", type=int, default=0, help="global seed (default 0)")
    p.add_argument(
        "--conditions",
        nargs="+",
        choices=CONDITION_NAMES,
        default=None,
        help="keypoint conditions (default: all)",
    )
    p.add_argument("--rig", choices=sorted(RIGS), default="oak-d", help="stereo rig preset (default oak-d)")
    p.add_argument(
        "--imu-mode", choices=IMU_MODES, default="model", help="IMU synthesis mode (default model)"
    )
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_build)


def cmd_build(args: argparse.Namespace) -> int:
    from edge.errors import SiposeError
    from edge.eval.synthesis import SynthSettings
    from edge.synth.conditions import CONDITION_NAMES

    try:
        from models.dataset import DatasetSettings, build_dataset
    except ImportError as exc:
        raise CliError(f"the training code (models/) is not installed: {exc}") from None
    start_s = time.monotonic()
    try:
        settings = DatasetSettings(
            seed=args.seed,
            conditions=tuple(args.conditions) if args.conditions else CONDITION_NAMES,
            synth=SynthSettings(rig=args.rig, imu_mode=args.imu_mode),
            workers=args.workers,
        )
        summary = build_dataset(args.mocap, args.out, settings, progress=not args.no_progress)
    except SiposeError as exc:
        raise CliError(str(exc)) from None
    print(
        f"{len(summary.built)} built, {len(summary.unchanged)} unchanged, {len(summary.failed)} failed "
        f"in {time.monotonic() - start_s:.1f} s; index: {summary.out_dir / 'index.json'}"
    )
    return EXIT_OK

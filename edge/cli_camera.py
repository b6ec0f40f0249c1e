"""`sipose camera`: calibrate a stereo camera, and show what a camera URL delivers.

    sipose camera calibrate (--video SIDE_BY_SIDE.mp4 [--every N] | --left-dir DIR --right-dir DIR)
                            --board 9x6 --square-mm 25 --out calib.json
                            [--min-boards N] [--alpha A] [--depth-range-m MIN MAX]
    sipose camera info URL|CALIB.json [--timeout-s S]

`info` prints the calibration and, for a camera URL, the first frame's size and time (or says none came).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from edge.cli import EXIT_FAILED, EXIT_NOT_FOUND, EXIT_OK, CliError


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    group = groups.add_parser("camera", help="stereo camera: calibrate, inspect")
    sub = group.add_subparsers(dest="camera_command", metavar="SUBCOMMAND")
    sub.required = True

    p = sub.add_parser("calibrate", help="checkerboard stereo calibration -> calibration JSON")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--video", metavar="SIDE_BY_SIDE", help="a side-by-side stereo video")
    source.add_argument("--left-dir", metavar="DIR", help="left images (paired with --right-dir by name)")
    p.add_argument("--right-dir", metavar="DIR", help="right images")
    p.add_argument(
        "--every", type=int, default=5, metavar="N", help="video: use every N-th frame (default 5)"
    )
    p.add_argument("--board", required=True, metavar="COLSxROWS", help="INNER corners of the board, e.g. 9x6")
    p.add_argument("--square-mm", type=float, required=True, metavar="MM", help="side of one square in mm")
    p.add_argument("--out", required=True, metavar="FILE.json", help="where to write the calibration")
    p.add_argument(
        "--min-boards", type=int, default=None, metavar="N", help="refuse below N boards (default 8)"
    )
    p.add_argument("--alpha", type=float, default=0.0, help="rectification crop: 0 valid pixels only, 1 all")
    p.add_argument(
        "--depth-range-m", type=float, nargs=2, default=None, metavar=("MIN", "MAX"), help="accepted depths"
    )
    p.add_argument("--name", default="uvc", help="camera name stored in the file (default uvc)")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("info", help="print a camera's calibration and first frame")
    p.add_argument("url", metavar="URL", help="oakd://[MXID], uvc://..., replay://DIR or a calibration .json")
    p.add_argument("--timeout-s", type=float, default=5.0, help="wait this long for the first frame")
    p.set_defaults(func=cmd_info)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from edge.camera.calibrate import MIN_BOARDS, Board, calibrate_stereo, pairs_from_dirs, pairs_from_video
    from edge.camera.source import DEFAULT_DEPTH_RANGE_M, CalibrationError

    if args.left_dir is not None and args.right_dir is None:
        raise CliError("--left-dir needs --right-dir")
    try:
        board = Board.parse(args.board, args.square_mm)
        pairs = (
            pairs_from_video(args.video, args.every)
            if args.video
            else pairs_from_dirs(args.left_dir, args.right_dir)
        )
        report = calibrate_stereo(
            pairs,
            board,
            min_boards=args.min_boards or MIN_BOARDS,
            depth_range_m=tuple(args.depth_range_m) if args.depth_range_m else DEFAULT_DEPTH_RANGE_M,
            alpha=args.alpha,
            name=args.name,
        )
    except CalibrationError as exc:
        raise CliError(f"calibration refused: {exc}", EXIT_FAILED) from None
    report.calibration.save(args.out)
    print(report.describe())
    print(report.calibration.describe())
    print(f"calibration: {args.out}")
    return EXIT_OK


def cmd_info(args: argparse.Namespace) -> int:
    from edge.camera.source import CameraNotFound, StereoCalibration, open_camera

    if "://" not in args.url and Path(args.url).suffix == ".json":
        print(StereoCalibration.load(args.url).describe())
        return EXIT_OK
    try:
        camera = open_camera(args.url)
    except CameraNotFound as exc:
        raise CliError(str(exc), EXIT_NOT_FOUND) from None
    with camera:
        print(f"url: {camera.url}")
        print(camera.calibration.describe())
        frame = camera.read(args.timeout_s)
        if frame is None:
            print(
                f"first frame: none within {args.timeout_s:g} s"
                + (" (end of recording)" if camera.ended else "")
            )
        else:
            print(
                f"first frame: seq {frame.seq}, t_host_s {frame.t_host_s:.3f}, left {frame.left.shape} "
                f"{frame.left.dtype}, right {frame.right.shape}"
            )
    return EXIT_OK

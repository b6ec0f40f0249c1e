"""`sipose recover`, `sipose replay` and `sipose export`: the commands on recorded MCAP files.

    sipose recover FILE.mcap [--out FILE]
    sipose replay FILE.mcap [--model NAME] [--out FILE] [--relift]
    sipose export FILE.mcap --format bvh|npz|csv [--out FILE]

recover writes a valid MCAP (default FILE.recovered.mcap) with every complete message, and prints how many
it kept, the time span kept and whether the source had ended cleanly. replay re-runs the pipeline on the
recorded raw inputs into FILE.replay.mcap (edge.recording.replay) and prints how fast it ran. export writes
the poses as BVH, NPZ or CSV (edge.recording.export; default FILE with the format's suffix). A file that
is not MCAP, or one that lacks what the command needs, exits 1 with one line saying so.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from edge.cli import EXIT_OK, CliError


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from edge.recording.export import FORMATS

    p = groups.add_parser("recover", help="salvage an unfinished MCAP recording into a valid file")
    p.add_argument("file", metavar="FILE", help="the MCAP recording to salvage")
    p.add_argument("--out", metavar="FILE", default=None, help="where to write (default FILE.recovered.mcap)")
    p.set_defaults(func=cmd_recover)

    p = groups.add_parser("replay", help="re-run the pipeline on a recording's raw inputs into a new one")
    p.add_argument("file", metavar="FILE", help="the MCAP recording to replay")
    p.add_argument(
        "--model",
        metavar="NAME",
        default=None,
        help="fusion model (default: the recording's, else the shipped sipose_fusion)",
    )
    p.add_argument("--out", metavar="FILE", default=None, help="where to write (default FILE.replay.mcap)")
    p.add_argument(
        "--relift", action="store_true", help="lift the recorded 2D keypoints again, not the recorded 3D ones"
    )
    p.set_defaults(func=cmd_replay)

    p = groups.add_parser("export", help="write a recording's poses as BVH, NPZ (AMASS-style) or CSV")
    p.add_argument("file", metavar="FILE", help="the MCAP recording (a replayed one works the same)")
    p.add_argument("--format", dest="fmt", required=True, choices=FORMATS, help="the output format")
    p.add_argument("--out", metavar="FILE", default=None, help="where to write (default FILE.<format>)")
    p.set_defaults(func=cmd_export)


@contextmanager
def progress_bar(desc: str, unit: str) -> Iterator[Callable[[int, int], None]]:
    """A `progress(done, total)` callback drawing a tqdm bar on stderr; shown only once a run has taken
    a second, so quick runs and early errors print nothing but their result."""
    from tqdm import tqdm

    bar = tqdm(desc=desc, unit=unit, file=sys.stderr, delay=1.0, leave=False)

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        yield update
    finally:
        bar.close()


def cmd_recover(args: argparse.Namespace) -> int:
    from edge.recording import RecordingError
    from edge.recording.recover import recover_mcap

    try:
        result = recover_mcap(args.file, args.out)
    except (RecordingError, OSError) as exc:
        raise CliError(str(exc)) from None
    print(f"kept {result.messages_kept} messages, {result.span_s:.3f} s -> {result.out}")
    for topic, count in sorted(result.messages_by_topic.items()):
        print(f"  {topic}: {count}")
    if result.orphan_messages:
        print(f"skipped {result.orphan_messages} messages of unknown channels")
    if result.ended_cleanly:
        print("source ended cleanly")
    else:
        print(f"source did not end cleanly: {result.stop_reason}")
    if result.end_ns is not None:
        print(f"last kept log_time_ns: {result.end_ns}")
    return EXIT_OK


def cmd_replay(args: argparse.Namespace) -> int:
    from edge.recording import RecordingError
    from edge.recording.replay import replay_recording

    try:
        with progress_bar("replay", "tick") as progress:
            result = replay_recording(args.file, args.out, args.model, progress, args.relift)
    except (RecordingError, OSError) as exc:
        raise CliError(str(exc)) from None
    print(f"replayed {result.source} with {result.model} -> {result.out}")
    print(f"ticks: {result.ticks}, poses: {result.poses}")
    speed = f"{result.speed_x:.1f}x real time"
    print(f"recorded {result.recorded_seconds:.2f} s in {result.wall_seconds:.2f} s wall: {speed}")
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from edge.recording import RecordingError
    from edge.recording.export import export_recording

    try:
        with progress_bar("export", "frame") as progress:
            result = export_recording(args.file, args.fmt, args.out, progress)
    except (RecordingError, OSError) as exc:
        raise CliError(str(exc)) from None
    held = f" ({result.filled_frames} hold the pose over skipped ticks)" if result.filled_frames else ""
    span = f"{result.seconds:.2f} s at {result.rate_hz:g} Hz"
    print(f"wrote {result.out}: {result.format}, {result.frames} frames{held}, {span}")
    return EXIT_OK

"""`sipose recover`: salvage a recording whose writer was killed or whose card filled up.

    sipose recover FILE.mcap [--out FILE]

Writes a valid MCAP (default FILE.recovered.mcap) with every complete message, and prints how many it
kept, the time span kept and whether the source had ended cleanly. A file that is not MCAP exits 1.
"""

from __future__ import annotations

import argparse

from edge.cli import EXIT_OK, CliError


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = groups.add_parser("recover", help="salvage an unfinished MCAP recording into a valid file")
    p.add_argument("file", metavar="FILE", help="the MCAP recording to salvage")
    p.add_argument("--out", metavar="FILE", default=None, help="where to write (default FILE.recovered.mcap)")
    p.set_defaults(func=cmd_recover)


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

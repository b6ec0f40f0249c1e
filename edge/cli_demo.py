"""`sipose demo`: the whole kit on simulated pods and camera (edge.demo, imported only when it runs)."""

from __future__ import annotations

import argparse
from pathlib import Path

from edge.output.udp import DEFAULT_ADDRESS as DEFAULT_UDP


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = groups.add_parser("demo", help="run the whole kit on simulated pods and camera (no hardware)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument(
        "--seconds", type=float, default=12.0, help="seconds of the bundled clip (4-12, default 12)"
    )
    p.add_argument("--udp", default=DEFAULT_UDP, help=f"pose stream address (default {DEFAULT_UDP})")
    p.add_argument(
        "--record", action="store_true",
        help="also record every raw input and pose as MCAP in OUT/recordings (sipose replay / export)",
    )  # fmt: skip
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from edge.cli import CliError
    from edge.demo import format_summary, run_demo

    if not 4.0 <= args.seconds <= 12.0:
        raise CliError(f"--seconds {args.seconds}: the bundled clip gives 4 to 12 s")
    args.out.mkdir(parents=True, exist_ok=True)
    result = run_demo(args.out, args.seconds, udp_address=args.udp, record=args.record)
    print(format_summary(result))
    return 0

"""The `sipose` command line: one argparse tree, each command group registered by its own module.

Expected failures (no pods, a bad argument, a pod that refused) print one clear line and exit non-zero;
only a bug shows a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from edge import __version__
from edge.errors import SiposeError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_NOT_FOUND = 2
EXIT_INTERRUPTED = 130


class CliError(SiposeError):
    """A failure the user can act on; `exit_code` is what the process exits with."""

    def __init__(self, message: str, exit_code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sipose", description="sipose motion-capture kit")
    parser.add_argument("--version", action="version", version=f"sipose {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log what the runtime does")
    groups = parser.add_subparsers(dest="group", metavar="COMMAND")
    groups.required = True
    # Each command group adds its own subparsers; later issues add theirs here.
    from edge import (
        cli_bench,
        cli_calibrate,
        cli_camera,
        cli_dataset,
        cli_demo,
        cli_eval,
        cli_kit,
        cli_pods,
        cli_record,
        cli_run,
        cli_service,
        cli_train,
    )

    cli_demo.register(groups)
    cli_pods.register(groups)
    cli_kit.register(groups)
    cli_dataset.register(groups)
    cli_train.register(groups)
    cli_eval.register(groups)
    cli_bench.register(groups)
    cli_camera.register(groups)
    cli_calibrate.register(groups)
    cli_run.register(groups)
    cli_service.register(groups)
    cli_record.register(groups)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verbose:
        import logging

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except CliError as exc:
        print(f"sipose: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except SiposeError as exc:
        print(f"sipose: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    # Run through the imported module, so `python -m edge.cli` and the console script share one CliError.
    from edge.cli import main as _main

    sys.exit(_main())

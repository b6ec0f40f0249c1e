"""`sipose kit flash FILE.uf2`: flash every connected pod, verify each, then assign body locations by motion.

    sipose kit flash pod-fw-rp2350.uf2                 # all USB pods, then the interactive assignment
    sipose kit flash FILE.uf2 --url sim://127.0.0.1:7001 --no-usb --mount DIR
    sipose kit flash --assign-only                     # only the assignment (pods keep their firmware)

Pods are found as `sipose pods` finds them (USB enumeration plus `--url URL`). The logic is in
`edge.pods.kit`; this module only parses arguments and reports.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from edge.cli import EXIT_NOT_FOUND, EXIT_OK, CliError
from edge.cli_pods import NO_PODS_HINT, running_manager
from edge.pods.kit import (
    AssignSettings,
    KitError,
    assign_locations,
    dotted,
    find_pods,
    flash_all,
    location_label,
)


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    kit = groups.add_parser("kit", help="the whole kit at once: flash every pod, assign body locations")
    commands = kit.add_subparsers(dest="command", metavar="SUBCOMMAND")
    commands.required = True
    p = commands.add_parser(
        "flash",
        help="flash every connected pod in turn, verify it, then assign body locations by waving each pod",
    )
    p.add_argument(
        "file", metavar="FILE.uf2", nargs="?", help="the pod firmware image (not with --assign-only)"
    )
    p.add_argument(
        "--url", action="append", default=[], metavar="URL", help="a pod to open explicitly (repeatable)"
    )
    p.add_argument("--no-usb", action="store_true", help="do not enumerate USB pods")
    p.add_argument("--mount", metavar="DIR", action="append", help="where the bootloader drive mounts")
    p.add_argument(
        "--timeout",
        metavar="S",
        type=float,
        default=30.0,
        help="seconds to wait at each flash step (default 30)",
    )
    p.add_argument(
        "--wave-timeout",
        type=float,
        default=AssignSettings.wave_timeout_s,
        metavar="S",
        help="seconds to wait for a pod to be waved before skipping its location "
        f"(default {AssignSettings.wave_timeout_s:g})",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--skip-assign", action="store_true", help="only flash; keep the body locations")
    mode.add_argument("--assign-only", action="store_true", help="only assign body locations; do not flash")
    p.set_defaults(func=cmd_kit_flash)


def cmd_kit_flash(args: argparse.Namespace) -> int:
    if not args.wave_timeout > 0:
        raise CliError(f"--wave-timeout {args.wave_timeout} must be > 0 seconds")
    if args.assign_only:
        if args.file is not None:
            raise CliError("--assign-only flashes nothing: leave out FILE.uf2")
    else:
        if args.file is None:
            raise CliError(
                "give the firmware image FILE.uf2 (or --assign-only to assign body locations only)"
            )
        _flash_every_pod(args)
        if args.skip_assign:
            return EXIT_OK
    _assign_every_pod(args)
    return EXIT_OK


def _flash_every_pod(args: argparse.Namespace) -> None:
    from edge.pods.flash import image_version

    # A bad image fails here (FlashError names what is wrong), before any pod is looked for or touched.
    if not Path(args.file).is_file():
        raise CliError(f"{args.file}: no such file")
    version, _family = image_version(args.file)
    try:
        pods = find_pods(args.url, scan_usb=not args.no_usb)
    except KitError as exc:  # a --url that does not answer
        raise CliError(str(exc), EXIT_NOT_FOUND) from None
    if not pods:
        raise CliError(NO_PODS_HINT, EXIT_NOT_FOUND)
    print(f"flashing {len(pods)} pod(s) with firmware {dotted(version)}, one after another")
    summary = flash_all(pods, args.file, args.mount, args.timeout, print_fn=print)
    print("summary:")
    for line in summary.lines():
        print(f"  {line}")
    if summary.failed:
        raise CliError(
            f"{len(summary.failed)} of {len(pods)} pod(s) failed to flash (reasons above); fix them and run "
            "`sipose kit flash FILE.uf2` again (pods already on the new firmware are simply flashed again), "
            "or assign the body locations now with `sipose kit flash --assign-only`"
        )


def _assign_every_pod(args: argparse.Namespace) -> None:
    settings = AssignSettings(wave_timeout_s=args.wave_timeout)
    with running_manager(args, args.url) as manager:
        print("assigning body locations: pick up each pod when asked and wave it (Ctrl-C stops; kept so far)")
        result = assign_locations(manager, settings)
        path = manager.locations.path
    print("assignment:")
    for location, serial in result.assigned.items():
        print(f"  {location_label(location)}: pod {serial}")
    for location in result.skipped:
        print(f"  {location_label(location)}: skipped")
    for location in result.unasked:
        print(f"  {location_label(location)}: no pod left to assign")
    print(f"saved in {path}")

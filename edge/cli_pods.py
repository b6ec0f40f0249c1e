"""`sipose pods ...`: list, monitor, set-location, calibrate and flash the IMU pods.

Every command finds pods the same way: USB enumeration plus any `--url URL` given (repeatable), and
for `list` / `monitor` also `--sim N` simulated pods started for the duration of the command.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import threading
import time
from collections.abc import Iterator, Sequence

from edge.cli import EXIT_NOT_FOUND, EXIT_OK, CliError
from edge.pods.client import PodClient
from edge.pods.errors import CommandFailed, PodError
from edge.pods.locations import PodLocations, parse_location
from edge.pods.manager import LatestSample, ManagerSettings, PodManager, PodStats
from edge.pods.protocol import BodyLocation, CommandStatus, SampleFlags
from edge.pods.transport import enumerate_pods

NO_PODS_HINT = (
    "no pods found. Check that each pod is plugged in with a data (not charge-only) USB cable and that "
    "its LED blinks; that `lsusb` lists 1209:000a; that a udev rule makes its /dev/hidraw* node readable "
    '(SUBSYSTEM=="hidraw", ATTRS{idVendor}=="1209", ATTRS{idProduct}=="000a", TAG+="uaccess", then '
    "`sudo udevadm control --reload && sudo udevadm trigger`); or name a pod with --url URL "
    "(e.g. --url sim://127.0.0.1:7001)"
)
ATTACH_TIMEOUT_S = 3.0
CALIBRATION_MIN_S, CALIBRATION_MAX_S = 0.5, 10.0


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    pods = groups.add_parser("pods", help="IMU pods: list, monitor, set-location, calibrate, flash")
    commands = pods.add_subparsers(dest="command", metavar="SUBCOMMAND")
    commands.required = True

    def common(parser: argparse.ArgumentParser, sim: bool = False) -> None:
        parser.add_argument(
            "--url", action="append", default=[], metavar="URL", help="a pod to open explicitly (repeatable)"
        )
        parser.add_argument("--no-usb", action="store_true", help="do not enumerate USB pods")
        if sim:
            parser.add_argument("--sim", type=int, default=0, metavar="N", help="also start N simulated pods")

    p = commands.add_parser("list", help="pods found, their identity, rates and counters")
    common(p, sim=True)
    p.add_argument("--seconds", type=float, default=1.0, help="how long to measure rates (default 1 s)")
    p.set_defaults(func=cmd_list)

    p = commands.add_parser("monitor", help="live per-pod rate, drops, gaps, temperature, orientation")
    common(p, sim=True)
    p.add_argument("--seconds", type=float, default=None, help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--interval", type=float, default=0.5, help="refresh interval in seconds")
    p.set_defaults(func=cmd_monitor)

    p = commands.add_parser("set-location", help="assign a pod to a body location (pod flash + pods.json)")
    common(p)
    p.add_argument("serial", help="the pod's serial (16 hex digits, see `sipose pods list`)")
    p.add_argument("location", help=", ".join(loc.name.lower() for loc in list(BodyLocation)[1:]))
    p.set_defaults(func=cmd_set_location)

    p = commands.add_parser("calibrate", help="gyro bias calibration of every pod (pods must be at rest)")
    common(p)
    p.add_argument("--seconds", type=float, default=2.0, help="calibration time, 0.5..10 s (default 2)")
    p.set_defaults(func=cmd_calibrate)

    p = commands.add_parser("flash", help="flash a firmware image (reboot to bootloader, copy, verify)")
    common(p)
    p.add_argument("file", metavar="FILE.uf2")
    p.add_argument("--pod", metavar="SERIAL", help="which pod, when several are connected")
    p.add_argument("--mount", metavar="DIR", action="append", help="where the bootloader drive mounts")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds to wait at each step (default 30)")
    p.set_defaults(func=cmd_flash)


# --- finding pods --------------------------------------------------------------------------------------


@contextlib.contextmanager
def simulators(count: int, motion: str = "walk") -> Iterator[list[str]]:
    """Start `count` pod simulators (distinct serials, the six body sites in order); yields their URLs."""
    if count <= 0:
        yield []
        return
    from edge.pods.simulator import SimulatorError, start_sim_pods

    try:
        sims = start_sim_pods(count, motion=motion)
    except SimulatorError as exc:
        raise CliError(f"cannot start {count} pod simulator(s): {exc}") from None
    try:
        yield [sim.url for sim in sims]
    finally:
        for sim in sims:
            sim.stop()


@contextlib.contextmanager
def running_manager(args: argparse.Namespace, urls: Sequence[str]) -> Iterator[PodManager]:
    """A started PodManager over USB + `urls`, once every explicit URL attached (or the timeout passed)."""
    locations = PodLocations.load()
    settings = ManagerSettings(urls=tuple(urls), scan_usb=not args.no_usb)
    manager = PodManager(settings, locations)
    manager.start()
    try:
        # Wait until every explicit URL and every pod USB lists now has attached (or the timeout).
        expected = len(urls) + (len(enumerate_pods()) if settings.scan_usb else 0)
        deadline = time.monotonic() + ATTACH_TIMEOUT_S
        while time.monotonic() < deadline:
            if sum(s.connected for s in manager.stats().values()) >= expected:
                break
            time.sleep(0.05)
        attached = {s.url for s in manager.stats().values() if s.connected}
        if not attached:
            raise CliError(NO_PODS_HINT, EXIT_NOT_FOUND)
        for url in urls:
            if url not in attached:
                print(f"sipose: warning: no pod answered at {url}", file=sys.stderr)
        yield manager
    finally:
        manager.stop()


def connected_serials(manager: PodManager) -> list[str]:
    return [serial for serial, s in sorted(manager.stats().items()) if s.connected]


# --- list ----------------------------------------------------------------------------------------------


def cmd_list(args: argparse.Namespace) -> int:
    with simulators(args.sim) as sim_urls, running_manager(args, [*args.url, *sim_urls]) as manager:
        time.sleep(max(0.0, args.seconds))
        for serial in connected_serials(manager):
            with contextlib.suppress(PodError):
                manager.refresh_info(serial)  # its measured IMU rate and counters, now
        stats = manager.stats()
    print(format_list(list(stats.values())))
    return EXIT_OK


def format_list(stats: list[PodStats]) -> str:
    header = (
        f"{'url':<28} {'serial':<16} {'location':<15} {'fw':<7} {'hardware':<9} "
        f"{'rate Hz':>7} {'fusion':>6} {'IMU Hz':>8} {'got Hz':>7} "
        f"{'samples':>8} {'missing':>7} {'pod-drop':>8} {'bad':>5} {'reconn':>6}"
    )
    lines = [header]
    for s in sorted(stats, key=lambda s: s.serial):
        info = s.info
        fw = info.fw_version_str if info else "?"
        hardware = info.hardware.name if info else "?"
        lines.append(
            f"{s.url:<28} {s.serial:<16} {s.location.name.lower():<15} {fw:<7} {hardware:<9} "
            f"{info.report_rate_hz if info else 0:>7} {info.fusion_rate_hz if info else 0:>6} "
            f"{info.measured_imu_rate_hz if info else 0.0:>8.2f} {s.rate_hz:>7.1f} "
            f"{s.samples:>8} {s.missing_samples:>7} {s.pod_dropped:>8} {s.bad_reports + s.bad_frames:>5} "
            f"{s.reconnects:>6}"
        )
    return "\n".join(lines)


# --- monitor -------------------------------------------------------------------------------------------


def euler_zyx_deg(quat_wxyz: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees, intrinsic z-y'-x'' (yaw about world z first)."""
    w, x, y, z = quat_wxyz
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def format_monitor(stats: dict[str, PodStats], latest: dict[str, LatestSample]) -> str:
    lines = [
        f"{'serial':<16} {'location':<15} {'Hz':>6} {'missing':>7} {'pod-drop':>8} {'bad':>4} "
        f"{'temp C':>6} {'rest':>4} {'roll':>7} {'pitch':>7} {'yaw':>7}  link"
    ]
    for serial, s in sorted(stats.items()):
        sample = latest[serial].sample if serial in latest else None
        if sample is not None:
            roll, pitch, yaw = euler_zyx_deg(sample.quat_world_from_sensor)
            at_rest = "yes" if sample.flags & SampleFlags.AT_REST else "no"
            pose = f"{sample.temperature_c:>6.1f} {at_rest:>4} {roll:>7.1f} {pitch:>7.1f} {yaw:>7.1f}"
        else:
            pose = f"{'-':>6} {'-':>4} {'-':>7} {'-':>7} {'-':>7}"
        link = "up" if s.connected else "DOWN (retrying)"
        lines.append(
            f"{serial:<16} {s.location.name.lower():<15} {s.rate_hz:>6.1f} {s.missing_samples:>7} "
            f"{s.pod_dropped:>8} {s.bad_reports + s.bad_frames:>4} {pose}  {link}"
        )
    return "\n".join(lines)


def cmd_monitor(args: argparse.Namespace) -> int:
    interactive = sys.stdout.isatty()
    with simulators(args.sim) as sim_urls, running_manager(args, [*args.url, *sim_urls]) as manager:
        end = None if args.seconds is None else time.monotonic() + args.seconds
        try:
            while end is None or time.monotonic() < end:
                time.sleep(args.interval)
                table = format_monitor(manager.stats(), manager.latest())
                # On a terminal redraw in place; piped, print one block per refresh.
                print("\x1b[H\x1b[J" + table if interactive else table + "\n", flush=True)
        except KeyboardInterrupt:
            pass
    return EXIT_OK


# --- set-location --------------------------------------------------------------------------------------


def cmd_set_location(args: argparse.Namespace) -> int:
    from edge.pods.locations import LocationsError, normalise_serial

    try:
        serial = normalise_serial(args.serial)
        location = parse_location(args.location)
    except LocationsError as exc:
        raise CliError(str(exc)) from None
    locations = PodLocations.load()
    with running_manager(args, args.url) as manager:
        if serial not in connected_serials(manager):
            found = ", ".join(connected_serials(manager))
            raise CliError(f"pod {serial} is not connected (connected: {found})", EXIT_NOT_FOUND)
        try:
            manager.write_location(serial, location)
        except PodError as exc:
            raise CliError(str(exc)) from None
    displaced = locations.assign(serial, location)
    locations.save()
    print(f"pod {serial} -> {location.name.lower()} (saved on the pod and in {locations.path})")
    if displaced:
        print(f"pod {displaced} was {location.name.lower()} before and is now unassigned in {locations.path}")
    return EXIT_OK


# --- calibrate -----------------------------------------------------------------------------------------


def cmd_calibrate(args: argparse.Namespace) -> int:
    if not CALIBRATION_MIN_S <= args.seconds <= CALIBRATION_MAX_S:
        raise CliError(f"--seconds {args.seconds} must be within {CALIBRATION_MIN_S}..{CALIBRATION_MAX_S}")
    duration_ms = round(args.seconds * 1000)
    with running_manager(args, args.url) as manager:
        serials = connected_serials(manager)
        print(f"calibrating the gyro of {len(serials)} pod(s) for {args.seconds:g} s; keep them still")
        results: dict[str, tuple[float, float, float] | str] = {}

        def calibrate(serial: str) -> None:
            client: PodClient = manager.client(serial)
            try:
                results[serial] = client.calibrate_gyro(duration_ms)
                client.save_calibration()
            except CommandFailed as exc:
                moved = CommandStatus.NOT_AT_REST.name in str(exc)
                results[serial] = "moved during calibration: keep it still and retry" if moved else str(exc)
            except PodError as exc:
                results[serial] = str(exc)

        # All pods at once: six pods should not take six times as long.
        threads = [threading.Thread(target=calibrate, args=(serial,)) for serial in serials]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    failed = 0
    for serial in serials:
        result = results.get(serial, "no result")
        if isinstance(result, str):
            failed += 1
            print(f"pod {serial}: FAILED: {result}")
        else:
            deg_s = ", ".join(f"{math.degrees(v):+.4f}" for v in result)
            rad_s = ", ".join(f"{v:+.6f}" for v in result)
            print(f"pod {serial}: gyro bias [{deg_s}] deg/s = [{rad_s}] rad/s, saved")
    if failed:
        raise CliError(f"{failed} of {len(serials)} pod(s) failed to calibrate")
    return EXIT_OK


# --- flash ---------------------------------------------------------------------------------------------


def cmd_flash(args: argparse.Namespace) -> int:
    from edge.pods.flash import flash_pod, image_version
    from edge.pods.transport import open_pod

    image_version(_existing(args.file))  # a bad image fails before any pod is touched
    candidates: list[tuple[str, str]] = []  # (url, serial)
    for url in args.url:
        try:
            with open_pod(url) as transport:
                candidates.append((url, PodClient(transport).info().serial))
        except PodError as exc:
            raise CliError(f"cannot reach pod {url}: {exc}", EXIT_NOT_FOUND) from None
    if not args.no_usb:
        candidates += [(e.url, e.serial) for e in enumerate_pods()]
    # One pod may be listed twice (an explicit URL and USB): keep the first of each serial.
    first_of_serial: dict[str, tuple[str, str]] = {}
    for url, serial in candidates:
        first_of_serial.setdefault(serial, (url, serial))
    candidates = list(first_of_serial.values())
    if args.pod:
        candidates = [c for c in candidates if c[1] == args.pod.upper()]
    if not candidates:
        raise CliError(NO_PODS_HINT if not args.pod else f"pod {args.pod} not found", EXIT_NOT_FOUND)
    if len(candidates) > 1:
        listed = ", ".join(serial for _, serial in candidates)
        raise CliError(f"several pods are connected ({listed}); choose one with --pod SERIAL")
    url, _ = candidates[0]
    result = flash_pod(url, args.file, args.mount, args.timeout, progress=print)
    print(f"flashed pod {result.serial}: {_dotted(result.old_version)} -> {_dotted(result.new_version)}")
    return EXIT_OK


def _existing(path: str) -> str:
    import os

    if not os.path.isfile(path):
        raise CliError(f"{path}: no such file")
    return path


def _dotted(version: Sequence[int]) -> str:
    return ".".join(str(v) for v in version)

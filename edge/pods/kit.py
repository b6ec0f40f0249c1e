"""Setting up a whole kit (sipose issue 6): flash every pod in turn, then assign body locations by motion.

    pods = find_pods(urls, scan_usb=True)
    summary = flash_all(pods, "pod-fw-rp2350.uf2")          # one pod after another, never stops early
    with PodManager(...) as manager:
        assign_locations(manager)                           # "pick up the pod for the PELVIS and wave it"

Flashing reuses `edge.pods.flash.flash_pod`; the image is validated before any pod is touched, a pod that
fails is reported with its reason and the next one is flashed anyway. The assignment watches the live
gyro of every pod not yet assigned in this run: the one pod clearly moving more than the rest is the one
the user picked up (`which_pod_moves`, a pure function); its LED blinks while the user confirms it. Each
confirmed location goes to the pod (saved in its flash) and to pods.json at once, so an interrupted run
keeps what was done.
"""

from __future__ import annotations

import builtins
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge.body.skeleton import IMU_SITE_ORDER
from edge.pods.client import PodClient
from edge.pods.errors import PodError
from edge.pods.flash import FlashResult, flash_pod, image_version
from edge.pods.manager import PodManager
from edge.pods.protocol import BodyLocation, SampleFlags
from edge.pods.transport import enumerate_pods, open_pod

# The six sites in the order the user is asked for them (pelvis, head, forearms, lower legs).
ASSIGN_ORDER: tuple[BodyLocation, ...] = tuple(BodyLocation.parse(name) for name in IMU_SITE_ORDER)

PrintFn = Callable[[str], None]
InputFn = Callable[[str], str]


class KitError(PodError):
    """A kit set-up step that cannot go on (unreachable pod URL, input ended); the message says what."""


@dataclass(frozen=True)
class PodRef:
    """A pod to flash: where to open it and which pod (serial) answered there."""

    url: str
    serial: str


def find_pods(urls: Sequence[str], scan_usb: bool = True) -> list[PodRef]:
    """Every pod at the explicit `urls` plus, with `scan_usb`, every pod USB lists; one per serial, sorted.

    KitError when an explicit URL does not answer: a mistyped URL should stop the run before any flashing.
    """
    found: dict[str, PodRef] = {}
    for url in urls:
        try:
            serial = _serial_at(url)
        except (PodError, OSError) as exc:
            raise KitError(f"cannot reach pod {url}: {exc}") from None
        found.setdefault(serial, PodRef(url, serial))
    if scan_usb:
        for endpoint in enumerate_pods():
            serial = endpoint.serial
            if not serial:  # a USB serial string the OS could not read: ask the pod itself
                try:
                    serial = _serial_at(endpoint.url)
                except (PodError, OSError):
                    continue
            # One pod may be listed twice (an explicit URL and USB): the first one wins.
            found.setdefault(serial, PodRef(endpoint.url, serial))
    return [found[serial] for serial in sorted(found)]


def _serial_at(url: str) -> str:
    with open_pod(url) as transport:
        return PodClient(transport).info().serial


# --- flashing ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FlashOutcome:
    """One pod's flash: `result` when it came back with the new version, else `error` says why not."""

    pod: PodRef
    result: FlashResult | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.result is not None


@dataclass(frozen=True)
class FlashSummary:
    version: tuple[int, int, int]
    outcomes: tuple[FlashOutcome, ...]

    @property
    def failed(self) -> list[FlashOutcome]:
        return [o for o in self.outcomes if not o.ok]

    def lines(self) -> list[str]:
        """One line per pod: `pod SERIAL: 0.0.9 -> 0.1.0 ok` or `pod SERIAL: FAILED: reason`."""
        lines = []
        for outcome in self.outcomes:
            if outcome.result is not None:
                old, new = dotted(outcome.result.old_version), dotted(outcome.result.new_version)
                lines.append(f"pod {outcome.pod.serial}: {old} -> {new} ok")
            else:
                lines.append(f"pod {outcome.pod.serial}: FAILED: {outcome.error}")
        return lines


def flash_all(
    pods: Sequence[PodRef],
    uf2_path: str | Path,
    mount_dir_candidates: Sequence[str | Path] | None = None,
    timeout_s: float = 30.0,
    print_fn: PrintFn = builtins.print,
) -> FlashSummary:
    """Flash `uf2_path` onto each pod in turn (see `flash_pod`); a failing pod does not stop the others.

    The image is checked first: a missing or invalid file raises (FlashError / KitError) before any pod
    is touched.
    """
    uf2_path = Path(uf2_path)
    if not uf2_path.is_file():
        raise KitError(f"{uf2_path}: no such file")
    version, _family = image_version(uf2_path)
    outcomes: list[FlashOutcome] = []
    for index, pod in enumerate(pods, start=1):
        print_fn(f"[{index}/{len(pods)}] flashing pod {pod.serial} at {pod.url}")
        try:
            result = flash_pod(pod.url, uf2_path, mount_dir_candidates, timeout_s, progress=print_fn)
        except (PodError, OSError) as exc:
            print_fn(f"pod {pod.serial}: FAILED: {exc}")
            outcomes.append(FlashOutcome(pod, error=str(exc)))
        else:
            outcomes.append(FlashOutcome(pod, result=result))
    return FlashSummary(version, tuple(outcomes))


def dotted(version: Sequence[int]) -> str:
    return ".".join(str(v) for v in version)


# --- which pod is being moved --------------------------------------------------------------------------

# A pod picked up and waved turns at several rad/s; one lying on a table or strapped to someone standing
# reads well under 0.2 rad/s (gyro noise and bias are ~0.01 rad/s).
MOVING_MEAN_GYRO_RPS = 1.0
# The mover must turn this many times faster than the next pod, so a bumped table is not a wave.
DOMINANCE_RATIO = 3.0


def which_pod_moves(
    gyro_magnitude_rps_by_serial: Mapping[str, np.ndarray | Sequence[float]],
    moving_mean_gyro_rps: float = MOVING_MEAN_GYRO_RPS,
    dominance_ratio: float = DOMINANCE_RATIO,
) -> str | None:
    """The one pod being moved, from each pod's recent gyro magnitudes |w| in rad/s (about the last 1 s).

    A pod moves when its mean |w| is at least `moving_mean_gyro_rps`. The answer is that pod's serial when
    it is the only one moving and its mean is at least `dominance_ratio` times every other pod's; None
    when nobody moves, several do, or the mover is not clearly ahead. A pod with no samples counts as still.
    """
    mean_rps = {
        serial: float(np.mean(np.abs(np.asarray(values, dtype=float)))) if len(values) else 0.0
        for serial, values in gyro_magnitude_rps_by_serial.items()
    }
    movers = [serial for serial, value in mean_rps.items() if value >= moving_mean_gyro_rps]
    if len(movers) != 1:
        return None
    mover = movers[0]
    runner_up_rps = max((v for s, v in mean_rps.items() if s != mover), default=0.0)
    return mover if mean_rps[mover] >= dominance_ratio * runner_up_rps else None


def recent_gyro_magnitude_rps(manager: PodManager, serial: str, window_s: float, now_s: float) -> np.ndarray:
    """|w| in rad/s of pod `serial`'s samples with host time within `window_s` before `now_s` (N,)."""
    series = manager.history(serial).series
    recent = series.t_host_s >= now_s - window_s
    return np.linalg.norm(series.gyr_sensor_rps[recent], axis=1)


# --- interactive assignment ----------------------------------------------------------------------------


@dataclass(frozen=True)
class AssignSettings:
    window_s: float = 1.0
    """How much recent motion `which_pod_moves` judges."""
    poll_interval_s: float = 0.1
    wave_timeout_s: float = 60.0
    """How long to wait for a pod to move before skipping the location."""
    identify_ms: int = 10_000
    """LED blink while the user confirms (stopped as soon as they answer)."""
    led_confirm_timeout_s: float = 1.0
    """How long to wait for the pod's samples to show IDENTIFYING after the blink command."""
    moving_mean_gyro_rps: float = MOVING_MEAN_GYRO_RPS
    dominance_ratio: float = DOMINANCE_RATIO

    def __post_init__(self) -> None:
        for name in ("window_s", "poll_interval_s", "wave_timeout_s", "led_confirm_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AssignSettings.{name}={getattr(self, name)!r} must be > 0")


@dataclass
class AssignResult:
    assigned: dict[BodyLocation, str] = field(default_factory=dict)
    """Location -> serial, confirmed in this run (on the pod and in pods.json)."""
    skipped: list[BodyLocation] = field(default_factory=list)
    """Locations the user skipped or no pod moved for."""
    unasked: list[BodyLocation] = field(default_factory=list)
    """Locations not asked because every connected pod already had one."""


def location_label(location: BodyLocation) -> str:
    """`LEFT FOREARM`, as the prompts say it."""
    return location.name.replace("_", " ")


def assign_locations(
    manager: PodManager,
    settings: AssignSettings | None = None,
    input_fn: InputFn = builtins.input,
    print_fn: PrintFn = builtins.print,
    order: Sequence[BodyLocation] = ASSIGN_ORDER,
) -> AssignResult:
    """Ask for each location in `order`, find the pod being waved, confirm it with its LED, assign it.

    Writes every confirmed location to the pod (saved in its flash) and to `manager.locations` (saved to
    pods.json at once). KitError when the input ends (EOF) before every location was asked; what was
    confirmed until then is kept.
    """
    settings = settings or AssignSettings()
    result = AssignResult()
    done: set[str] = set()
    for position, location in enumerate(order):
        if not [s for s in _connected(manager) if s not in done]:
            result.unasked = list(order[position:])
            break
        serial = _ask_for(manager, location, done, settings, input_fn, print_fn)
        if serial is None:
            result.skipped.append(location)
            continue
        try:
            _assign(manager, serial, location, print_fn)
        except PodError as exc:
            # The pod went away or refused: pods.json keeps its old entry; rerun with --assign-only.
            print_fn(f"pod {serial}: could not be assigned to the {location_label(location)}: {exc}")
            result.skipped.append(location)
            continue
        done.add(serial)
        result.assigned[location] = serial
    return result


def _ask_for(
    manager: PodManager,
    location: BodyLocation,
    done: set[str],
    settings: AssignSettings,
    input_fn: InputFn,
    print_fn: PrintFn,
) -> str | None:
    """The serial the user confirmed for `location`, or None (skipped, or nobody moved in time)."""
    label = location_label(location)
    print_fn(f"pick up the pod for the {label} and wave it")
    rejected: set[str] = set()  # pods the user said are not this one
    deadline_s = time.monotonic() + settings.wave_timeout_s
    while True:
        serial = _wait_for_mover(manager, done | rejected, deadline_s, settings)
        if serial is None:
            print_fn(f"no single pod moved within {settings.wave_timeout_s:g} s; skipping the {label}")
            return None
        blinking = _blink(manager, serial, settings)
        led = "LED blinking" if blinking else "LED blink not confirmed by the pod"
        try:
            answer = _ask(input_fn, print_fn, f"pod {serial} ({led}): {label}? [Y/n/s(kip)] ")
        finally:
            _stop_blink(manager, serial)
        if answer == "y":
            return serial
        if answer == "s":
            print_fn(f"skipping the {label}")
            return None
        rejected.add(serial)
        print_fn(f"not pod {serial}: put it down, then pick up the pod for the {label} and wave it")


def _ask(input_fn: InputFn, print_fn: PrintFn, prompt: str) -> str:
    """'y', 'n' or 's' (empty means yes); asks again on anything else."""
    while True:
        try:
            text = input_fn(prompt).strip().lower()
        except EOFError:
            raise KitError(
                "input ended before every body location was asked (the ones confirmed are saved)"
            ) from None
        if text in ("", "y", "yes"):
            return "y"
        if text in ("n", "no"):
            return "n"
        if text in ("s", "skip"):
            return "s"
        print_fn(f"please answer y, n or s, not {text!r}")


def _connected(manager: PodManager) -> list[str]:
    return sorted(serial for serial, s in manager.stats().items() if s.connected)


def _wait_for_mover(
    manager: PodManager, excluded: set[str], deadline_s: float, settings: AssignSettings
) -> str | None:
    while True:
        now_s = time.monotonic()
        candidates = [s for s in _connected(manager) if s not in excluded]
        gyro_rps = {s: recent_gyro_magnitude_rps(manager, s, settings.window_s, now_s) for s in candidates}
        mover = which_pod_moves(gyro_rps, settings.moving_mean_gyro_rps, settings.dominance_ratio)
        if mover is not None or now_s >= deadline_s:
            return mover
        time.sleep(settings.poll_interval_s)


def _blink(manager: PodManager, serial: str, settings: AssignSettings) -> bool:
    """Start the identify blink; True once the pod's own samples carry IDENTIFYING (it really blinks)."""
    try:
        manager.client(serial).identify(settings.identify_ms)
    except PodError:
        return False
    deadline_s = time.monotonic() + settings.led_confirm_timeout_s
    while time.monotonic() < deadline_s:
        latest = manager.latest().get(serial)
        if latest is not None and latest.sample.flags & SampleFlags.IDENTIFYING:
            return True
        time.sleep(0.02)
    return False


def _stop_blink(manager: PodManager, serial: str) -> None:
    try:
        manager.client(serial).identify(0)
    except PodError:
        pass  # the blink ends by itself after identify_ms


def _assign(manager: PodManager, serial: str, location: BodyLocation, print_fn: PrintFn) -> None:
    """`location` on pod `serial` (its flash) and in pods.json; any other pod that had it loses it."""
    manager.write_location(serial, location)
    # Another connected pod may hold the location on its own flash (not in pods.json): clear it there too,
    # or the manager would see two pods at one site.
    for other in _connected(manager):
        if other != serial and manager.location_of(other) is location:
            try:
                manager.write_location(other, BodyLocation.UNASSIGNED)
            except PodError as exc:
                print_fn(f"pod {other}: could not clear its old location {location.name.lower()}: {exc}")
            manager.locations.forget(other)
            print_fn(f"pod {other} was {location.name.lower()} before and is now unassigned")
    displaced = manager.locations.assign(serial, location)
    manager.locations.save()
    if displaced is not None and displaced not in _connected(manager):
        print_fn(
            f"pod {displaced} (not connected) was {location.name.lower()} before; unassigned in pods.json"
        )
    print_fn(f"pod {serial} -> {location.name.lower()} (saved on the pod and in {manager.locations.path})")

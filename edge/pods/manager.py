"""The pod manager: finds pods, keeps one reader thread per pod, fits each pod's clock, buffers samples.

    manager = PodManager(ManagerSettings(urls=("sim://127.0.0.1:7001",)), PodLocations.load())
    manager.start()
    frame = manager.samples_at(camera_times_s)   # {BodyLocation: Resampled}
    manager.stop()

Per link (a URL) one thread: open_pod -> PodClient.info() (serial, location) -> read_report loop ->
decode -> clock fit -> the pod's ring buffer. Pods are keyed by serial, so a pod that disappears and
comes back (replugged on another hidraw node, or a restarted simulator on the same URL) continues its
own counters, its sequence-gap accounting and its buffer: the pipeline never stops for it. Explicit URLs
are retried forever; enumerated USB pods are re-found by a periodic scan.

This module does no USB, framing or filtering itself: transports, client, protocol, clock fit and
resampling are their own modules.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from edge.pods.client import PodClient
from edge.pods.clock import ClockFit, ClockFitSettings
from edge.pods.errors import PodError, PodTimeout, ProtocolError
from edge.pods.locations import PodLocations
from edge.pods.protocol import BodyLocation, InfoReport, SampleReport, decode_report
from edge.pods.resample import DEFAULT_MAX_GAP_S, PodSeries, Resampled, interpolate, resample
from edge.pods.transport import PodTransport, enumerate_pods, open_pod
from edge.priority import TICK_PRIORITY

log = logging.getLogger(__name__)

SEQ_MODULO = 1 << 32
DROPPED_COUNT_MODULO = 1 << 16
# A report arriving up to this many seq behind the newest is late (reordered); further back, the pod rebooted.
LATE_WINDOW_SAMPLES = 64
# Pod time after a reboot before its gap is measured with the new clock fit.
REBOOT_GAP_FIT_S = 0.5


@dataclass(frozen=True)
class ManagerSettings:
    """What the manager opens and how it buffers; defaults suit six 200 Hz pods."""

    urls: tuple[str, ...] = ()
    """Pods to open explicitly (simulators, I2C, a serial port); retried forever when they go away."""
    scan_usb: bool = True
    """Also attach every pod `enumerate_pods()` finds, rescanning every `scan_interval_s`."""
    scan_interval_s: float = 1.0
    retry_interval_s: float = 0.2
    """Wait between attempts to (re)open an explicit URL."""
    read_timeout_s: float = 0.2
    """How long a reader waits for a report before checking whether it should stop."""
    buffer_s: float = 30.0
    """Seconds of samples each pod's ring buffer keeps (at the pod's highest rate, 200 Hz)."""
    max_report_rate_hz: int = 200
    max_gap_s: float = DEFAULT_MAX_GAP_S
    """Resampling does not interpolate across holes longer than this."""
    rate_window_s: float = 1.0
    """Host-time window over which `stats().rate_hz` counts samples."""
    clock: ClockFitSettings = field(default_factory=ClockFitSettings)

    def __post_init__(self) -> None:
        for name in ("scan_interval_s", "retry_interval_s", "read_timeout_s", "buffer_s", "max_gap_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ManagerSettings.{name}={getattr(self, name)!r} must be > 0")
        if not isinstance(self.urls, tuple):
            raise ValueError(f"ManagerSettings.urls must be a tuple of URLs, got {self.urls!r}")

    @property
    def buffer_capacity_samples(self) -> int:
        return int(self.buffer_s * self.max_report_rate_hz) + 1


@dataclass(frozen=True)
class PodStats:
    """A snapshot of one pod's counters (cumulative since the manager first saw the pod)."""

    serial: str
    url: str
    location: BodyLocation
    connected: bool
    info: InfoReport | None
    received: int
    """Input reports read from the link, good or bad."""
    samples: int
    """Reports decoded as SAMPLE and accepted."""
    bad_by_reason: dict[str, int]
    """Reports the decoder rejected, by ProtocolError.reason ("crc", "short", ...), plus "not_sample"."""
    bad_frames: int
    """Frames the link's framing dropped (broken COBS, wrong length), summed over connections."""
    missing_samples: int
    """Samples absent according to `seq` (gaps; across a reattach too, as long as the pod did not reboot)."""
    pod_dropped: int
    """Of those, the ones the pod says it dropped itself (dropped_count deltas, USB back-pressure)."""
    late: int
    """Reports that came after a later one (already counted missing, then taken back; not buffered)."""
    duplicates: int
    reconnects: int
    """Times the pod came back after its link went away."""
    reboots: int
    """Times the pod's seq and clock started over (a power cycle or restarted simulator)."""
    reboot_missing_samples_est: int
    """Samples estimated lost across reboots, from the host-time gap and the report rate (counted once the
    rebooted pod's clock fit has REBOOT_GAP_FIT_S of data)."""
    outage_s: float
    """Host time between the last sample before and the first after each interruption, summed."""
    clock_drift_ppm: float
    clock_resets: int
    clock_warm: bool
    rate_hz: float
    """Samples per second received over the last `rate_window_s`."""
    last_t_host_s: float | None

    @property
    def link_lost(self) -> int:
        """Missing samples that the pod did send: lost or corrupted on the link."""
        return self.missing_samples - self.pod_dropped

    @property
    def bad_reports(self) -> int:
        return sum(self.bad_by_reason.values())


@dataclass(frozen=True)
class LatestSample:
    serial: str
    location: BodyLocation
    t_host_s: float
    sample: SampleReport


@dataclass(frozen=True)
class TickSample:
    """One pod at one tick: its samples resampled there (M = 1), and when the sample after it arrived."""

    resampled: Resampled
    arrived_s: float | None  # None: no sample after the tick yet (the tick is early, or the pod is gone)
    # That sample's time on the pod's fitted clock (host clock): when it was sent plus the quickest transport
    # the fit has seen, so `arrived_s - t_sample_s` is the link's jitter and any wait before it was stamped.
    t_sample_s: float | None = None


@dataclass(frozen=True)
class PodHistory:
    """Every buffered sample of one pod, oldest first (N of them)."""

    seq: np.ndarray  # (N,) int64
    t_pod_us: np.ndarray  # (N,) int64
    t_host_s: np.ndarray  # (N,) host time of the sample, as the clock fit stood when it was received
    t_receive_s: np.ndarray  # (N,) host time the report was read from the link
    series: PodSeries


def _tick_sample(resampled: Resampled, first: tuple[float, float] | None) -> TickSample:
    """`first`: (t_receive_s, t_host_s) of the first sample at or after the tick, or None."""
    return TickSample(resampled, *(first if first is not None else (None, None)))


def _invalid(t_host_s: float) -> Resampled:
    nan4, nan3 = np.full((1, 4), np.nan), np.full((1, 3), np.nan)
    return Resampled(np.array([t_host_s]), nan4, nan3, nan3.copy(), np.zeros(1, dtype=bool))


class _Ring:
    """Fixed-capacity sample buffer in numpy arrays; the caller holds the pod's lock."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.count = 0
        self._next = 0
        self.pushes = 0
        self._last_disorder = -(2**62)  # the push index of the last time that went backwards
        self.seq = np.zeros(capacity, dtype=np.int64)
        self.t_pod_us = np.zeros(capacity, dtype=np.int64)
        self.t_host_s = np.zeros(capacity)
        self.t_receive_s = np.zeros(capacity)
        self.quat = np.zeros((capacity, 4))
        self.acc = np.zeros((capacity, 3))
        self.gyr = np.zeros((capacity, 3))

    def push(self, sample: SampleReport, t_host_s: float, t_receive_s: float) -> None:
        i = self._next
        self.seq[i] = sample.seq
        self.t_pod_us[i] = sample.t_pod_us
        self.t_host_s[i] = t_host_s
        self.t_receive_s[i] = t_receive_s
        self.quat[i] = sample.quat_world_from_sensor
        self.acc[i] = sample.acc_world_mps2
        self.gyr[i] = sample.gyr_sensor_rps
        if self.count and not t_host_s > self.t_host_s[i - 1]:
            self._last_disorder = self.pushes  # not strictly increasing: history() filters, bracket() won't
        self.pushes += 1
        self._next = (i + 1) % self.capacity
        self.count = min(self.count + 1, self.capacity)

    def last_t_host_s(self) -> float | None:
        return float(self.t_host_s[self._next - 1]) if self.count else None

    def bracket(self, t_s: float, last_n: int):
        """The samples around host time `t_s` among the newest `last_n`, as `resample` would pick them:
        ((lo row, hi row) or None when outside, (t_receive_s, t_host_s) of the first sample at or after t_s
        or None), rows = (t_host_s, quat, acc, gyr); None for the general path (times not strictly
        increasing)."""
        n = min(self.count, max(0, last_n))
        if n < 2 or self.pushes - self._last_disorder <= n:
            return None
        cap, t = self.capacity, self.t_host_s
        j = (self._next - 1) % cap  # the newest
        if t_s > t[j]:
            return None, None  # nothing at or after the tick yet
        oldest = (self._next - n) % cap
        while j != oldest:  # back to the first sample at or after t_s
            i = (j - 1) % cap
            if t[i] < t_s:
                break
            j = i
        if j == oldest:
            if t_s < t[j]:
                return None, (float(self.t_receive_s[j]), float(t[j]))  # before the window
            lo, hi = j, (j + 1) % cap  # an exact hit on the first sample: resample's first pair
        else:
            lo, hi = (j - 1) % cap, j
        row = lambda k: (float(t[k]), self.quat[k].copy(), self.acc[k].copy(), self.gyr[k].copy())  # noqa: E731
        return (row(lo), row(hi)), (float(self.t_receive_s[j]), float(t[j]))

    def history(self, last_n: int | None = None) -> PodHistory:
        """The buffered samples, oldest first; `last_n` only the newest ones (cheap, for a live tick)."""
        n = self.count if last_n is None else min(self.count, max(0, last_n))
        start = (self._next - n) % self.capacity
        order = (start + np.arange(n)) % self.capacity
        t_host_s = self.t_host_s[order]
        # A clock refit after a reboot can put a new sample a hair before the last old one; keep the
        # series strictly increasing for the resampler by dropping such samples from the view.
        keep = np.ones(n, dtype=bool)
        if n > 1:
            keep[1:] = t_host_s[1:] > np.maximum.accumulate(t_host_s)[:-1]
        order = order[keep]
        series = PodSeries(
            t_host_s=self.t_host_s[order],
            quat_world_from_sensor=self.quat[order],
            acc_world_mps2=self.acc[order],
            gyr_sensor_rps=self.gyr[order],
        )
        return PodHistory(
            self.seq[order], self.t_pod_us[order], series.t_host_s, self.t_receive_s[order], series
        )


@dataclass
class _Counts:
    """The cumulative counters of one pod, named and documented as in `PodStats`."""

    received: int = 0
    samples: int = 0
    missing_samples: int = 0
    pod_dropped: int = 0
    late: int = 0
    duplicates: int = 0
    reconnects: int = 0
    reboots: int = 0
    reboot_missing_samples_est: int = 0
    outage_s: float = 0.0


class _PodState:
    """Everything the manager knows about one pod (by serial); guarded by `lock`."""

    def __init__(self, serial: str, settings: ManagerSettings) -> None:
        self.serial = serial
        self.lock = threading.Lock()
        self.url = ""
        self.connected = False
        self.info: InfoReport | None = None
        self.clock = ClockFit(settings.clock)
        self.ring = _Ring(settings.buffer_capacity_samples)
        self.latest: SampleReport | None = None  # its host time is `ring.last_t_host_s()`
        self.counts = _Counts()
        self.bad_by_reason: Counter[str] = Counter()
        self.bad_frames_closed = 0  # from links already closed
        self.link: PodTransport | None = None
        self.last_seq: int | None = None
        self.last_t_pod_us = 0
        self.last_dropped_count = 0
        self.first_t_receive_s = 0.0
        # After a reboot, until the new clock fit settles: (last old sample's host time, first new t_pod_us).
        self.reboot_pending: tuple[float, int] | None = None
        # Seqs received lately, to tell a duplicate from a late report (deque: bounded, oldest out).
        self.recent_seqs: deque[int] = deque(maxlen=LATE_WINDOW_SAMPLES)
        self.interrupted = False  # the link went away since the last sample

    def last_t_host_s(self) -> float:
        """Fitted host time of the newest sample; only asked once there is one."""
        t_host_s = self.ring.last_t_host_s()
        assert t_host_s is not None, "no sample yet"
        return t_host_s


class PodManager:
    """Attaches pods, reads them on background threads, answers `samples_at` / `latest` / `stats`."""

    def __init__(
        self, settings: ManagerSettings | None = None, locations: PodLocations | None = None
    ) -> None:
        self.settings = settings or ManagerSettings()
        self.locations = locations if locations is not None else PodLocations(path=None)
        self._pods: dict[str, _PodState] = {}
        self._pods_lock = threading.Lock()
        self._new_sample = threading.Condition()  # notified by samples at or after _waiting_for_s
        self._waiting_for_s = float("inf")
        self._notified = 0  # how many such samples came in (wait_for_samples_after)
        self._links: dict[str, threading.Thread] = {}  # url -> its reader thread
        self._stop = threading.Event()
        self._scanner: threading.Thread | None = None
        # Called (serial, location, SampleReport, fitted host time s) for every accepted sample, from the
        # reader threads: the recorder's hook. Must not block.
        self.on_sample: Callable[[str, BodyLocation, SampleReport, float], None] | None = None

    # --- lifecycle -------------------------------------------------------------------------------------

    def start(self) -> None:
        """Start a reader per explicit URL and, if enabled, the USB scanner; returns immediately."""
        for url in self.settings.urls:
            self.add_url(url)
        if self.settings.scan_usb:
            self._scanner = threading.Thread(target=self._scan_loop, name="pod-scanner", daemon=True)
            self._scanner.start()

    def add_url(self, url: str, retry: bool = True) -> None:
        """Attach the pod at `url` (no-op when a reader for it already runs)."""
        with self._pods_lock:
            thread = self._links.get(url)
            if thread is not None and thread.is_alive():
                return
            thread = threading.Thread(
                target=self._link_loop, args=(url, retry), name=f"pod {url}", daemon=True
            )
            self._links[url] = thread
        thread.start()

    def stop(self) -> None:
        """Stop every reader and close every link (waits for the threads)."""
        self._stop.set()
        threads = list(self._links.values()) + ([self._scanner] if self._scanner else [])
        for thread in threads:
            thread.join(timeout=self.settings.read_timeout_s + 5.0)

    def __enter__(self) -> PodManager:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait_for_pods(self, count: int, timeout_s: float) -> bool:
        """Block until `count` pods are connected and streaming, or `timeout_s` passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            streaming = [s for s in self.stats().values() if s.connected and s.samples > 0]
            if len(streaming) >= count:
                return True
            time.sleep(0.05)
        return False

    # --- queries ---------------------------------------------------------------------------------------

    def client(self, serial: str) -> PodClient:
        """A client over pod `serial`'s live link, for commands while samples keep flowing.

        PodError when the pod is not connected now. The link stays owned by the manager: do not close it.
        """
        with self._pods_lock:
            state = self._pods.get(serial)
        link = state.link if state is not None else None
        if link is None:
            raise PodError(f"pod {serial} is not connected")
        return PodClient(link)

    def refresh_info(self, serial: str) -> InfoReport:
        """Read INFO again over the live link (counters, measured IMU rate) and keep it."""
        info = self.client(serial).info()
        with self._pods_lock:
            state = self._pods[serial]
        with state.lock:
            state.info = info
        return info

    def write_location(self, serial: str, location: BodyLocation) -> InfoReport:
        """Set pod `serial`'s body location on the pod itself (saved to its flash) and check that it now
        reports it; PodError if it does not. (pods.json is the caller's: PodLocations.)"""
        client = self.client(serial)
        client.set_body_location(location)
        client.save_calibration()
        info = self.refresh_info(serial)
        if info.body_location is not location:
            raise PodError(f"pod {serial} still reports {info.body_location.name.lower()} after the command")
        return info

    def serials(self) -> list[str]:
        with self._pods_lock:
            return sorted(self._pods)

    def location_of(self, serial: str) -> BodyLocation:
        """pods.json wins; otherwise the location the pod itself reports (set by command, saved in flash)."""
        with self._pods_lock:
            state = self._pods.get(serial)
        if state is None:
            return self.locations.location_of(serial) or BodyLocation.UNASSIGNED
        return self._location(state)

    def _location(self, state: _PodState) -> BodyLocation:
        assigned = self.locations.location_of(state.serial)
        if assigned is not None:
            return assigned
        return state.info.body_location if state.info is not None else BodyLocation.UNASSIGNED

    def stats(self) -> dict[str, PodStats]:
        """Counters of every pod seen so far, by serial."""
        with self._pods_lock:
            states = list(self._pods.values())
        result = {}
        for state in states:
            with state.lock:
                result[state.serial] = self._stats(state, time.monotonic())
        return result

    def _stats(self, state: _PodState, now_s: float) -> PodStats:
        """One pod's snapshot (caller holds its lock)."""
        link_frames = state.link.bad_frame_count if state.link is not None else 0
        ring = state.ring
        window_start_s = now_s - self.settings.rate_window_s
        recent = int(np.count_nonzero(ring.t_receive_s[: ring.count] >= window_start_s))
        # A pod seen for less than the window: count over the time it has been seen.
        seen_s = min(self.settings.rate_window_s, now_s - state.first_t_receive_s)
        return PodStats(
            serial=state.serial,
            url=state.url,
            location=self._location(state),
            connected=state.connected,
            info=state.info,
            bad_by_reason=dict(state.bad_by_reason),
            bad_frames=state.bad_frames_closed + link_frames,
            clock_drift_ppm=state.clock.drift_ppm,
            clock_resets=state.clock.reset_count,
            clock_warm=state.clock.is_warm,
            rate_hz=recent / seen_s if recent > 1 and seen_s > 0 else 0.0,
            last_t_host_s=ring.last_t_host_s(),
            **dataclasses.asdict(state.counts),
        )

    def latest(self) -> dict[str, LatestSample]:
        """The newest sample of every pod that has sent one, by serial."""
        with self._pods_lock:
            states = list(self._pods.values())
        out = {}
        for state in states:
            with state.lock:
                if state.latest is None:
                    continue
                out[state.serial] = LatestSample(
                    state.serial, self._location(state), state.last_t_host_s(), state.latest
                )
        return out

    def history(self, serial: str) -> PodHistory:
        """Every buffered sample of pod `serial` (KeyError if never seen)."""
        with self._pods_lock:
            state = self._pods[serial]
        with state.lock:
            return state.ring.history()

    def samples_at(self, t_host_s: np.ndarray) -> dict[BodyLocation, Resampled]:
        """Every located pod's samples resampled at the host times `t_host_s` (M,), with a valid mask."""
        out: dict[BodyLocation, Resampled] = {}
        for serial in self.serials():
            location = self.location_of(serial)
            if location is BodyLocation.UNASSIGNED:
                continue
            out[location] = resample(self.history(serial).series, t_host_s, self.settings.max_gap_s)
        return out

    def _awaited(self) -> list[_PodState]:
        """The pods a tick waits for: connected and located."""
        with self._pods_lock:
            states = [st for st in self._pods.values() if st.connected]
        return [st for st in states if self._location(st) is not BodyLocation.UNASSIGNED]

    def wait_for_samples_after(self, t_host_s: float, deadline_s: float) -> bool:
        """Block until every connected, located pod has a sample at or after `t_host_s` (True), or until
        the host time `deadline_s` (False): a tick is processed the moment its inputs are in.

        No wake-up is lost between a look at the rings and the wait: the time waited for is set before the
        first look, and a sample at or after it counts `_notified` up, which the wait checks first."""
        self._waiting_for_s = t_host_s
        try:
            while True:
                with self._new_sample:
                    notified = self._notified
                pending = False
                for state in self._awaited():
                    with state.lock:
                        last = state.ring.last_t_host_s()
                    if last is None or last < t_host_s:
                        pending = True
                        break
                if not pending:
                    return True
                remaining_s = deadline_s - time.monotonic()
                if remaining_s <= 0:
                    return False
                with self._new_sample:
                    if self._notified == notified:  # nothing came in since the look
                        self._new_sample.wait(timeout=min(remaining_s, 0.002))
        finally:
            self._waiting_for_s = float("inf")

    def tick(self, t_host_s: float, recent_s: float = 0.1) -> dict[BodyLocation, TickSample]:
        """Every located pod resampled at one host time, from its newest `recent_s` of samples only (the
        live pipeline's per-frame call), with the host time the first sample after `t_host_s` arrived.

        The same values as `resample` on each pod's recent history (tested), found faster: each ring is
        searched back from its newest sample for the pair around the tick (a few steps: the tick waited for
        the sample after it), and the pairs of all pods are interpolated in one call. A ring whose recent
        times are not strictly increasing (a clock refit after a reboot) takes the general path."""
        last_n = int(recent_s * self.settings.max_report_rate_hz) + 2
        with self._pods_lock:
            states = list(self._pods.values())
        out: dict[BodyLocation, TickSample] = {}
        pairs: list[tuple[BodyLocation, tuple, tuple]] = []  # (location, ring rows lo/hi, first sample after)
        for state in states:
            location = self._location(state)
            if location is BodyLocation.UNASSIGNED:
                continue
            with state.lock:
                found = state.ring.bracket(t_host_s, last_n)
                if found is None:  # not a plain case: the general path
                    history = state.ring.history(last_n)
            if found is None:
                after = np.searchsorted(history.t_host_s, t_host_s, side="left")
                first = None
                if after < history.t_host_s.size:
                    first = (float(history.t_receive_s[after]), float(history.t_host_s[after]))
                t = np.array([t_host_s])
                out[location] = _tick_sample(resample(history.series, t, self.settings.max_gap_s), first)
            elif found[0] is None or found[0][1][0] - found[0][0][0] > self.settings.max_gap_s:
                out[location] = _tick_sample(_invalid(t_host_s), found[1])  # outside, or across a gap
            else:
                pairs.append((location, found[0], found[1]))  # type: ignore[arg-type]
        if pairs:
            lo = [p[1][0] for p in pairs]
            hi = [p[1][1] for p in pairs]
            quat, acc, gyr = interpolate(
                np.array([r[0] for r in lo]), np.array([r[0] for r in hi]),
                np.array([r[1] for r in lo]), np.array([r[1] for r in hi]),
                np.array([r[2] for r in lo]), np.array([r[2] for r in hi]),
                np.array([r[3] for r in lo]), np.array([r[3] for r in hi]),
                np.full(len(pairs), t_host_s),
            )  # fmt: skip
            for k, (location, _, first) in enumerate(pairs):
                one = Resampled(np.array([t_host_s]), quat[k : k + 1], acc[k : k + 1], gyr[k : k + 1],
                                np.ones(1, dtype=bool))  # fmt: skip
                out[location] = _tick_sample(one, first)
        return out

    # --- reader threads --------------------------------------------------------------------------------

    def _scan_loop(self) -> None:
        while not self._stop.is_set():
            try:
                endpoints = enumerate_pods()
            except (PodError, OSError) as exc:
                log.warning("pod enumeration failed: %s", exc)
                endpoints = []
            for endpoint in endpoints:
                # USB pods come back under a new device node: a fresh reader, attached by serial.
                self.add_url(endpoint.url, retry=False)
            self._stop.wait(self.settings.scan_interval_s)

    def _link_loop(self, url: str, retry: bool) -> None:
        while not self._stop.is_set():
            try:
                transport = open_pod(url)
            except (PodError, OSError) as exc:
                log.debug("cannot open %s: %s", url, exc)
                if not retry:
                    return
                self._stop.wait(self.settings.retry_interval_s)
                continue
            try:
                self._serve(url, transport)
            except (PodError, OSError) as exc:
                log.info("pod %s went away: %s", url, exc)
            finally:
                transport.close()
            if not retry:
                return
            self._stop.wait(self.settings.retry_interval_s)

    def _serve(self, url: str, transport: PodTransport) -> None:
        info = _read_info(PodClient(transport))
        state = self._attach(info, url, transport)
        if state is None:
            return
        try:
            self._read_loop(state, transport)
        finally:
            with state.lock:
                state.connected = False
                state.interrupted = True
                state.bad_frames_closed += transport.bad_frame_count
                state.link = None

    def _attach(self, info: InfoReport, url: str, transport: PodTransport) -> _PodState | None:
        with self._pods_lock:
            state = self._pods.get(info.serial)
            if state is None:
                state = self._pods[info.serial] = _PodState(info.serial, self.settings)
                log.info("pod %s attached at %s", info.serial, url)
            elif state.connected:
                # The same pod seen through a second link (e.g. hidraw and serial): keep the first.
                log.info("pod %s already attached at %s; ignoring %s", info.serial, state.url, url)
                return None
            else:
                state.counts.reconnects += 1
                log.info("pod %s re-attached at %s", info.serial, url)
            with state.lock:
                state.url, state.info, state.connected, state.link = url, info, True, transport
        return state

    def _read_loop(self, state: _PodState, transport: PodTransport) -> None:
        # PodDisconnected propagates: `_link_loop` logs it and reopens the URL.
        while not self._stop.is_set():
            data = transport.read_report(self.settings.read_timeout_s)
            if data is None:
                continue
            t_receive_s = time.monotonic()
            TICK_PRIORITY.wait()  # stamped; processed once a running tick is out (edge.priority)
            with state.lock:
                state.counts.received += 1
                try:
                    report = decode_report(data)
                except ProtocolError as exc:
                    state.bad_by_reason[exc.reason] += 1
                    continue
                if not isinstance(report, SampleReport):
                    state.bad_by_reason["not_sample"] += 1
                    continue
                accepted = self._accept(state, report, t_receive_s)
            listener = self.on_sample
            if accepted is not None and listener is not None:
                # Outside the lock: the recorder writes every raw sample as it was received and fitted.
                listener(state.serial, self._location(state), report, accepted)

    def _accept(self, state: _PodState, sample: SampleReport, t_receive_s: float) -> float | None:
        """Sequence accounting, clock fit and buffering of one good sample (caller holds the lock); its
        fitted host time, or None for a duplicate or a late report (not buffered)."""
        if state.last_seq is not None:
            delta = (sample.seq - state.last_seq) % SEQ_MODULO
            went_back = delta >= SEQ_MODULO // 2
            pod_clock_back = sample.t_pod_us < state.last_t_pod_us
            if delta == 0 or sample.seq in state.recent_seqs:
                state.counts.duplicates += 1
                return None
            if went_back and SEQ_MODULO - delta <= LATE_WINDOW_SAMPLES and pod_clock_back:
                # An earlier report arriving after a later one: it was counted missing, take that back.
                state.counts.late += 1
                state.counts.missing_samples -= 1
                state.recent_seqs.append(sample.seq)
                return None
            if went_back or pod_clock_back:
                self._note_reboot(state, sample)
            else:
                state.counts.missing_samples += delta - 1
                dropped_delta = (sample.dropped_count - state.last_dropped_count) % DROPPED_COUNT_MODULO
                state.counts.pod_dropped += dropped_delta
                if state.interrupted:
                    # Same pod clock, same fit: the new sample's host time is good at once.
                    gap_s = state.clock.host_time_s(sample.t_pod_us) - state.last_t_host_s()
                    state.counts.outage_s += max(0.0, gap_s)
        if state.counts.samples == 0:
            state.first_t_receive_s = t_receive_s
        state.interrupted = False
        state.recent_seqs.append(sample.seq)
        state.last_seq = sample.seq
        state.last_t_pod_us = sample.t_pod_us
        state.last_dropped_count = sample.dropped_count
        state.clock.update(sample.t_pod_us, t_receive_s)
        t_host_s = state.clock.host_time_s(sample.t_pod_us)
        state.ring.push(sample, t_host_s, t_receive_s)
        state.latest = sample
        state.counts.samples += 1
        if t_host_s >= self._waiting_for_s:  # only wake the tick thread for what it waits on
            with self._new_sample:
                self._notified += 1
                self._new_sample.notify_all()
        if state.reboot_pending is not None and state.clock.span_s >= REBOOT_GAP_FIT_S:
            self._settle_reboot_gap(state)
        return t_host_s

    def _note_reboot(self, state: _PodState, sample: SampleReport) -> None:
        # seq restarted, so the missing count cannot come from seq: it is estimated from the time gap
        # once the new clock fit has settled (the first reports after a boot wait behind INFO and are late).
        if state.reboot_pending is not None:
            self._settle_reboot_gap(state)
        state.counts.reboots += 1
        state.reboot_pending = (state.last_t_host_s(), sample.t_pod_us)
        state.clock.reset()
        state.recent_seqs.clear()

    def _settle_reboot_gap(self, state: _PodState) -> None:
        assert state.reboot_pending is not None
        last_old_t_host_s, first_new_t_pod_us = state.reboot_pending
        state.reboot_pending = None
        gap_s = max(0.0, state.clock.host_time_s(first_new_t_pod_us) - last_old_t_host_s)
        state.counts.outage_s += gap_s
        rate_hz = state.info.report_rate_hz if state.info is not None else self.settings.max_report_rate_hz
        state.counts.reboot_missing_samples_est += max(0, round(gap_s * rate_hz) - 1)


def _read_info(client: PodClient, attempts: int = 5) -> InfoReport:
    """INFO, retried a few times: one answer corrupted or lost on a noisy link is no reason to give up."""
    for _ in range(attempts - 1):
        try:
            return client.info()
        except (ProtocolError, PodTimeout) as exc:
            log.debug("INFO from %s failed, retrying: %s", client.transport.url, exc)
    return client.info()

"""`i2c://BUS/ADDR`: an ICM-45686 wired to the edge computer's own I2C bus, presented as a pod.

The host does here what a pod's firmware does: a worker thread drains the IMU FIFO, runs VQF (the `vqf`
package: the same algorithm as the pod's `vqf-rs`) at the IMU's real output rate as measured against the
host clock, and emits the same 64-byte SAMPLE reports a USB pod sends (`edge.pods.protocol`). INFO and
COMMAND / COMMAND_RESULT are answered as a pod would: hardware = HOST_I2C, a serial derived from bus and
address, and the commands that make sense on a host (SET_BODY_LOCATION, SET_RATE, CALIBRATE_GYRO,
TIME_SYNC, RESET_COUNTERS); the others answer UNKNOWN_COMMAND, bad arguments BAD_ARGUMENT.

I2C errors are counted and the IMU is re-initialised after them; a chip that silently lost its
configuration (a brown-out) is noticed by the FIFO running dry and re-initialised too. The pod clock
(`t_pod_us`) is CLOCK_MONOTONIC since the transport opened; each sample is stamped with the host time its
FIFO slot stands for. Reports the reader does not collect fill a bounded queue, then are dropped and
counted like USB back-pressure on a pod (`dropped_count`, SAMPLES_DROPPED), so fusion never stalls.
"""

from __future__ import annotations

import math
import queue
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from vqf import VQF

import edge
from edge.pods.errors import PodDisconnected, PodError, ProtocolError
from edge.pods.icm45686 import (
    FIFO_CAPACITY_PACKETS,
    FifoOverflow,
    FifoSample,
    Icm45686,
    Icm45686Config,
    ImuBusError,
    ImuError,
    SMBusLike,
)
from edge.pods.protocol import (
    CALIBRATION_DURATION_MS,
    REPORT_RATES_HZ,
    REPORT_SIZE,
    BodyLocation,
    CalibFlags,
    Command,
    CommandReport,
    CommandResultReport,
    CommandStatus,
    Hardware,
    InfoReport,
    LedCode,
    ReportId,
    SampleFlags,
    SampleReport,
)
from edge.pods.transport import PodTransport, split_url

STANDARD_GRAVITY_MPS2 = 9.80665
# Stillness during CALIBRATE_GYRO: VQF's own rest thresholds (restThGyr 2 deg/s, restThAcc 0.5 m/s^2).
CALIB_REST_GYR_RPS = math.radians(2.0)
CALIB_REST_ACC_MPS2 = 0.5
# VQF starts with a 0.5 deg/s bias uncertainty; below 0.2 deg/s the on-line estimate is usable.
BIAS_CONVERGED_SIGMA_RPS = math.radians(0.2)
# The measured IMU rate is trusted after this long, and VQF is re-tuned when it is this far off.
RATE_WINDOW_MIN_S = 1.0
RATE_RETUNE_REL = 1e-3
RATE_RETUNE_INTERVAL_S = 2.0
# Sample times come from the tightest of the FIFO reads over this window (see `_process`).
ENVELOPE_WINDOW_S = 1.0


@dataclass(frozen=True)
class I2cPodSettings:
    """How the host emulates the pod. Defaults mirror the firmware's (400 Hz fusion, 200 Hz reports)."""

    fusion_rate_hz: int = 400
    report_rate_hz: int = 200
    poll_interval_s: float = 0.005  # a 2 KiB FIFO holds 128 packets: 320 ms at 400 Hz
    queue_reports: int = 256  # reports waiting for `read_report` before they are dropped (~1.3 s)
    stall_timeout_s: float = 0.1  # no FIFO data this long: check the chip's configuration
    reinit_backoff_s: float = 0.02
    gone_after_s: float = 2.0  # no successful I2C transaction this long: PodDisconnected

    def __post_init__(self) -> None:
        if self.report_rate_hz not in REPORT_RATES_HZ:
            raise ValueError(f"report_rate_hz {self.report_rate_hz} is not one of {REPORT_RATES_HZ}")


def parse_i2c_url(url: str) -> tuple[int, int]:
    """`i2c://1/0x68` -> (bus 1, address 0x68); PodError names the expected form."""
    _, rest = split_url(url)
    bus_text, sep, addr_text = rest.partition("/")
    try:
        if not sep:
            raise ValueError("missing /ADDR")
        bus, address = int(bus_text, 10), int(addr_text, 0)
    except ValueError:
        raise PodError(f"pod URL {url!r} must be i2c://BUS/ADDR, e.g. i2c://1/0x68") from None
    if not 0x08 <= address <= 0x77:
        raise PodError(f"pod URL {url!r}: I2C address 0x{address:02X} outside 0x08..0x77")
    return bus, address


def serial_for(bus: int, address: int) -> str:
    """A stable 16-hex-digit serial: "12C0", the bus number (8 digits) and the address (4 digits)."""
    return f"12C0{bus:08X}{address:04X}"


def _fw_version() -> tuple[int, int, int]:
    parts = [int(p) for p in edge.__version__.split(".")[:3] if p.isdigit()]
    parts += [0] * (3 - len(parts))
    return (parts[0], parts[1], parts[2])


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) v for q = (w, x, y, z)."""
    w, u = q[0], q[1:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


class _GyroCalibration:
    """A running CALIBRATE_GYRO: collects raw samples for `duration_us`, then judges stillness."""

    def __init__(self, token: int, duration_us: int, start_us: int) -> None:
        self.token = token
        self.end_us = start_us + duration_us
        self.gyr: list[tuple[float, float, float]] = []
        self.acc: list[tuple[float, float, float]] = []

    def add(self, sample: FifoSample) -> None:
        self.gyr.append(sample.gyr_sensor_rps)
        self.acc.append(sample.acc_sensor_mps2)

    def result(self) -> tuple[CommandStatus, np.ndarray]:
        if len(self.gyr) < 10:
            return CommandStatus.NOT_AT_REST, np.zeros(3)
        gyr = np.asarray(self.gyr)
        bias = gyr.mean(axis=0)
        still_gyr = float(np.abs(gyr - bias).max()) < CALIB_REST_GYR_RPS
        # The accelerometer vector, not its norm: a turn keeps the norm but swings gravity around.
        acc = np.asarray(self.acc)
        still_acc = float(np.linalg.norm(acc - acc.mean(axis=0), axis=1).max()) < CALIB_REST_ACC_MPS2
        return (CommandStatus.OK if still_gyr and still_acc else CommandStatus.NOT_AT_REST), bias


class I2cPod:
    """The pod logic over one IMU, without threads: `poll()` drains the FIFO and returns new reports.

    Callers serialise access (the transport holds a lock around every call)."""

    def __init__(
        self,
        imu: Icm45686,
        serial: str,
        settings: I2cPodSettings | None = None,
    ) -> None:
        self.imu = imu
        self.serial = serial
        self.settings = settings or I2cPodSettings()
        self._clock_ns = time.monotonic_ns  # the FIFO batches are stamped on this clock
        self.boot_ns = self._clock_ns()
        self.report_rate_hz = self.settings.report_rate_hz
        self.body_location = BodyLocation.UNASSIGNED
        self.imu_who_am_i = 0
        self.i2c_error_count = 0
        self.imu_reinit_count = 0
        self.fifo_overflow_count = 0
        self.dropped_count = 0
        self.seq = 0
        self.gyro_calib_rps: np.ndarray | None = None
        self.time_synced = False
        self.temperature_c = 0.0
        self._calibration: _GyroCalibration | None = None
        self._result = CommandResultReport(0, 0, CommandStatus.NO_COMMAND, 0)
        self._pending_flags = SampleFlags(0)
        self._initialised_once = False
        self._needs_init = True
        self._next_init_ns = 0
        self.last_ok_ns = self.boot_ns
        self._filter_rate_hz = float(self.settings.fusion_rate_hz)
        self._vqf = VQF(1.0 / self._filter_rate_hz)
        self._last_retune_ns = 0
        self._reset_timing()

    # --- clock ---
    def clock_ns(self) -> int:
        return self._clock_ns()

    def now_us(self) -> int:
        return (self._clock_ns() - self.boot_ns) // 1000

    @property
    def measured_rate_hz(self) -> float:
        """The IMU's real output rate against the host clock (the nominal rate until measured)."""
        if self._rate_t0_ns is None or self._last_count_ns - self._rate_t0_ns < RATE_WINDOW_MIN_S * 1e9:
            return float(self.settings.fusion_rate_hz)
        return self._rate_packets * 1e9 / (self._last_count_ns - self._rate_t0_ns)

    def _reset_timing(self) -> None:
        self._rate_t0_ns: int | None = None
        self._rate_packets = 0
        self._last_count_ns = 0
        self._last_sample_ns = self._clock_ns()
        self._last_t_sample_ns: int | None = None
        self._next_report_ns: int | None = None
        self._sample_index = 0
        self._envelope: deque[tuple[int, int]] = deque()

    # --- the worker's step ---
    def poll(self) -> list[bytes]:
        """One firmware-loop step: (re)initialise if needed, drain the FIFO, fuse, return due reports."""
        now_ns = self._clock_ns()
        if self._needs_init:
            if now_ns < self._next_init_ns:
                return []
            self._try_init()
            if self._needs_init:
                return []
        try:
            batch = self.imu.read_fifo(FIFO_CAPACITY_PACKETS)
            if not batch.samples and now_ns - self._last_sample_ns > self.settings.stall_timeout_s * 1e9:
                if not self.imu.config_intact():
                    raise ImuError("the IMU stopped producing data and lost its configuration")
                self._last_sample_ns = now_ns
        except FifoOverflow:
            # Samples were lost inside the chip (the reader fell behind): indices no longer map onto
            # time, so timing starts afresh; the orientation carries on.
            self.fifo_overflow_count += 1
            self._reset_timing()
            return []
        except ImuBusError:
            self.i2c_error_count += 1
            self._imu_failed()
            return []
        except ImuError:
            self._imu_failed()
            return []
        self.last_ok_ns = self._clock_ns()
        return self._process(batch.samples, batch.count_ns)

    def _try_init(self) -> None:
        try:
            self.imu_who_am_i = self.imu.init()
        except ImuBusError:
            self.i2c_error_count += 1
            self.imu_who_am_i = 0
            self._next_init_ns = self._clock_ns() + int(self.settings.reinit_backoff_s * 1e9)
            return
        except ImuError as err:
            self.imu_who_am_i = getattr(err, "who_am_i", 0)
            self._next_init_ns = self._clock_ns() + int(self.settings.reinit_backoff_s * 1e9)
            return
        if self._initialised_once:
            self.imu_reinit_count += 1
        self.mark_initialised()

    def mark_initialised(self) -> None:
        """The IMU has just been (re)initialised: its FIFO is empty and fresh timing starts."""
        self._initialised_once = True
        self._needs_init = False
        self.last_ok_ns = self._clock_ns()
        self._reset_timing()

    def _imu_failed(self) -> None:
        self._pending_flags |= SampleFlags.IMU_ERROR
        self._needs_init = True
        self._next_init_ns = self._clock_ns() + int(self.settings.reinit_backoff_s * 1e9)

    def _process(self, packets: list[FifoSample], count_ns: int) -> list[bytes]:
        if not packets:
            return []
        self._last_sample_ns = count_ns
        if self._rate_t0_ns is None:
            # The first batch only anchors the rate window: its packets piled up before count_ns.
            self._rate_t0_ns = count_ns
        else:
            self._rate_packets += len(packets)
        self._last_count_ns = count_ns
        self._maybe_retune(count_ns)
        period_ns = 1e9 / self.measured_rate_hz
        first_index = self._sample_index
        self._sample_index += len(packets)
        newest_index = self._sample_index - 1
        # Sample i was written at offset + i * period. Each read bounds the newest sample's time from
        # above (it was in the FIFO when the count was read), so the tightest bound over the last
        # second is the offset: a lower envelope, free of the poll loop's scheduling jitter.
        self._envelope.append((count_ns, newest_index))
        while count_ns - self._envelope[0][0] > ENVELOPE_WINDOW_S * 1e9:
            self._envelope.popleft()
        offset_ns = min(t - i * period_ns for t, i in self._envelope)
        reports = []
        for k, sample in enumerate(packets):
            t_ns = int(offset_ns + (first_index + k) * period_ns)
            if self._last_t_sample_ns is not None:
                t_ns = max(t_ns, self._last_t_sample_ns + 1000)  # strictly increasing, by >= 1 us
            self._last_t_sample_ns = t_ns
            if not sample.valid:
                continue  # a sensor still starting: its slot passes, nothing to fuse
            report = self._fuse(sample, t_ns)
            if report is not None:
                reports.append(report)
        return reports

    def _maybe_retune(self, now_ns: int) -> None:
        """Run VQF at the measured rate: rebuild it with the new sample time, keeping its state."""
        rate_hz = self.measured_rate_hz
        if abs(rate_hz / self._filter_rate_hz - 1.0) < RATE_RETUNE_REL:
            return
        if now_ns - self._last_retune_ns < RATE_RETUNE_INTERVAL_S * 1e9:
            return
        state = self._vqf.state
        self._vqf = VQF(1.0 / rate_hz)
        self._vqf.state = state
        self._filter_rate_hz = rate_hz
        self._last_retune_ns = now_ns

    def _fuse(self, sample: FifoSample, t_ns: int) -> bytes | None:
        t_us = (t_ns - self.boot_ns) // 1000
        if self._calibration is not None:
            self._calibration.add(sample)
            if t_us >= self._calibration.end_us:
                self._finish_calibration(t_us)
        gyr = np.asarray(sample.gyr_sensor_rps, dtype=float)
        if self.gyro_calib_rps is not None:
            gyr = gyr - self.gyro_calib_rps
        acc = np.asarray(sample.acc_sensor_mps2, dtype=float)
        self._vqf.update(np.ascontiguousarray(gyr), np.ascontiguousarray(acc))
        self.temperature_c = sample.temperature_c
        if sample.acc_over_range:
            self._pending_flags |= SampleFlags.ACC_OVER_RANGE
        if sample.gyr_over_range:
            self._pending_flags |= SampleFlags.GYR_OVER_RANGE
        report_period_ns = 1e9 / self.report_rate_hz
        if self._next_report_ns is None or t_ns - self._next_report_ns > 2 * report_period_ns:
            self._next_report_ns = t_ns  # first sample, or resynchronise after a gap
        # Half a sample period of slack, so a 200 Hz report lands on every 2nd 400 Hz sample instead of
        # slipping to the 3rd whenever the IMU runs a little fast.
        if t_ns + 0.5e9 / self._filter_rate_hz < self._next_report_ns:
            return None
        self._next_report_ns += int(report_period_ns)
        return self._sample_report(gyr, acc, t_us)

    def _sample_report(self, gyr_rps: np.ndarray, acc_mps2: np.ndarray, t_us: int) -> bytes:
        quat = np.asarray(self._vqf.getQuat6D(), dtype=float)
        bias_rps, bias_sigma_rps = self._vqf.getBiasEstimate()
        acc_world = _rotate(quat, acc_mps2) - np.array([0.0, 0.0, STANDARD_GRAVITY_MPS2])
        flags = self._pending_flags
        if self._vqf.getRestDetected():
            flags |= SampleFlags.AT_REST
        if self.gyro_calib_rps is not None:
            flags |= SampleFlags.GYRO_CALIBRATED
        if self.time_synced:
            flags |= SampleFlags.TIME_SYNCED
        if bias_sigma_rps < BIAS_CONVERGED_SIGMA_RPS:
            flags |= SampleFlags.BIAS_CONVERGED
        gyr_corrected = gyr_rps - np.asarray(bias_rps)
        report = SampleReport(
            seq=self.seq & 0xFFFFFFFF,
            t_pod_us=t_us,
            flags=flags,
            quat_world_from_sensor=(float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
            acc_world_mps2=(float(acc_world[0]), float(acc_world[1]), float(acc_world[2])),
            gyr_sensor_rps=(float(gyr_corrected[0]), float(gyr_corrected[1]), float(gyr_corrected[2])),
            temperature_c=self.temperature_c,
            dropped_count=self.dropped_count & 0xFFFF,
            body_location=self.body_location,
        )
        self.seq += 1
        self._pending_flags = SampleFlags(0)
        return report.encode()

    def report_dropped(self) -> None:
        """The reader's queue was full: the report is lost, counted like USB back-pressure."""
        self.dropped_count += 1
        self._pending_flags |= SampleFlags.SAMPLES_DROPPED

    # --- feature reports ---
    def led_code(self) -> LedCode:
        if self._needs_init:
            return LedCode.IMU_ERROR if self._initialised_once or self.i2c_error_count else LedCode.BOOT
        if self._calibration is not None:
            return LedCode.CALIBRATING
        return LedCode.OK

    def info(self) -> bytes:
        bias_rps, _ = self._vqf.getBiasEstimate()
        applied = np.asarray(bias_rps, dtype=float)
        calib_flags = CalibFlags(0)
        if self.gyro_calib_rps is not None:
            applied = applied + self.gyro_calib_rps
            calib_flags |= CalibFlags.GYRO_BIAS_STORED
        return InfoReport(
            fw_version=_fw_version(),
            hardware=Hardware.HOST_I2C,
            serial=self.serial,
            body_location=self.body_location,
            imu_who_am_i=self.imu_who_am_i,
            report_rate_hz=self.report_rate_hz,
            fusion_rate_hz=self.settings.fusion_rate_hz,
            measured_imu_rate_mhz=round(self.measured_rate_hz * 1000),
            uptime_ms=self.now_us() // 1000 & 0xFFFFFFFF,
            usb_dropped_count=self.dropped_count & 0xFFFFFFFF,
            i2c_error_count=self.i2c_error_count & 0xFFFFFFFF,
            imu_reinit_count=self.imu_reinit_count & 0xFFFF,
            fifo_overflow_count=self.fifo_overflow_count & 0xFFFF,
            calib_flags=calib_flags,
            status=self.led_code(),
            gyro_bias_rps=(float(applied[0]), float(applied[1]), float(applied[2])),
            temperature_c=self.temperature_c,
        ).encode()

    def command_result(self) -> bytes:
        return self._result.encode()

    def handle_command(self, report: bytes) -> None:
        """A COMMAND feature report (already checked to be 64 bytes with id COMMAND).

        As on the pod: a command byte outside `Command` answers UNKNOWN_COMMAND, any other decode failure
        (a CRC mismatch) BAD_CRC, both echoing the command and token bytes received."""
        now_us = self.now_us()
        try:
            decoded = CommandReport.decode(report)
        except ProtocolError as err:
            status = CommandStatus.UNKNOWN_COMMAND if err.reason == "enum" else CommandStatus.BAD_CRC
            self._result = CommandResultReport(report[1], report[2], status, now_us)
            return
        status, payload = self._run_command(decoded.command, decoded.token, decoded.args, now_us)
        self._result = CommandResultReport(decoded.command, decoded.token, status, now_us, payload)

    def _run_command(
        self, command: Command, token: int, args: bytes, now_us: int
    ) -> tuple[CommandStatus, bytes]:
        if command == Command.SET_BODY_LOCATION:
            if args[0] not in BodyLocation._value2member_map_:
                return CommandStatus.BAD_ARGUMENT, b""
            self.body_location = BodyLocation(args[0])
            return CommandStatus.OK, b""
        if command == Command.SET_RATE:
            (rate_hz,) = struct.unpack_from("<H", args)
            if rate_hz not in REPORT_RATES_HZ:
                return CommandStatus.BAD_ARGUMENT, b""
            self.report_rate_hz = rate_hz
            return CommandStatus.OK, b""
        if command == Command.CALIBRATE_GYRO:
            (duration_ms,) = struct.unpack_from("<H", args)
            low, high = CALIBRATION_DURATION_MS
            if not low <= duration_ms <= high:
                return CommandStatus.BAD_ARGUMENT, b""
            if self._calibration is not None:
                return CommandStatus.BUSY, b""
            self._calibration = _GyroCalibration(token, duration_ms * 1000, now_us)
            return CommandStatus.PENDING, b""
        if command == Command.TIME_SYNC:
            self.time_synced = True
            return CommandStatus.OK, struct.pack("<Q", now_us)
        if command == Command.RESET_COUNTERS:
            self.i2c_error_count = self.imu_reinit_count = self.fifo_overflow_count = self.dropped_count = 0
            return CommandStatus.OK, b""
        # IDENTIFY (no LED), CALIBRATE_ACCEL, SAVE_CALIBRATION (no flash), REBOOT_BOOTLOADER: not on a host.
        return CommandStatus.UNKNOWN_COMMAND, b""

    def _finish_calibration(self, now_us: int) -> None:
        calibration = self._calibration
        assert calibration is not None
        self._calibration = None
        status, raw_bias = calibration.result()
        payload = b""
        if status == CommandStatus.OK:
            self.gyro_calib_rps = raw_bias
            # The calibrated bias replaces VQF's estimate, which now starts from zero residual.
            self._vqf.setBiasEstimate(np.zeros(3), -1.0)
            payload = struct.pack("<3f", *raw_bias)
        if self._result.token == calibration.token and self._result.command == Command.CALIBRATE_GYRO:
            self._result = CommandResultReport(
                Command.CALIBRATE_GYRO, calibration.token, status, now_us, payload
            )


class I2cPodTransport(PodTransport):
    """PodTransport over an `I2cPod` driven by a worker thread (the pod's firmware loop, on the host)."""

    def __init__(self, url: str, pod: I2cPod, bus: SMBusLike) -> None:
        self.url = url
        self.pod = pod
        self._bus = bus
        self._lock = threading.Lock()
        self._reports: queue.Queue[bytes] = queue.Queue(maxsize=pod.settings.queue_reports)
        self._stop = threading.Event()
        self._gone: str | None = None
        self._closed = False
        self._worker = threading.Thread(target=self._run, name=f"i2c-pod {url}", daemon=True)
        self._worker.start()

    @property
    def boot_monotonic_ns(self) -> int:
        """CLOCK_MONOTONIC at t_pod_us = 0."""
        return self.pod.boot_ns

    def _run(self) -> None:
        settings = self.pod.settings
        while not self._stop.is_set():
            with self._lock:
                reports = self.pod.poll()
                for report in reports:
                    try:
                        self._reports.put_nowait(report)
                    except queue.Full:
                        self.pod.report_dropped()
                silent_s = (self.pod.clock_ns() - self.pod.last_ok_ns) * 1e-9
            if silent_s > settings.gone_after_s:
                self._gone = f"{self.url}: no I2C answer for {silent_s:.1f} s"
                return
            self._stop.wait(settings.poll_interval_s)

    def _check_alive(self) -> None:
        if self._closed:
            raise PodDisconnected(f"{self.url}: transport closed")
        if self._gone is not None:
            raise PodDisconnected(self._gone)

    def read_report(self, timeout_s: float) -> bytes | None:
        self._check_alive()
        try:
            return self._reports.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            self._check_alive()
            return None

    def get_feature(self, report_id: int) -> bytes:
        self._check_alive()
        with self._lock:
            if report_id == ReportId.INFO:
                return self.pod.info()
            if report_id == ReportId.COMMAND_RESULT:
                return self.pod.command_result()
        raise PodError(
            f"{self.url}: no feature report 0x{report_id:02X}; a pod has INFO (2) and COMMAND_RESULT (4)"
        )

    def set_feature(self, report: bytes) -> None:
        self._check_alive()
        report = bytes(report)
        if len(report) != REPORT_SIZE:
            raise ProtocolError("short" if len(report) < REPORT_SIZE else "long", f"{len(report)} bytes")
        if report[0] != ReportId.COMMAND:
            raise ProtocolError("report_id", f"feature report 0x{report[0]:02X} cannot be written")
        with self._lock:
            self.pod.handle_command(report)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._worker is not threading.current_thread():
            self._worker.join(timeout=2.0)
        close = getattr(self._bus, "close", None)
        if close is not None:
            close()


def open_i2c_pod(
    url: str,
    bus: SMBusLike | None = None,
    settings: I2cPodSettings | None = None,
) -> I2cPodTransport:
    """Open `i2c://BUS/ADDR`. `bus` replaces `smbus2.SMBus(BUS)` (tests inject a fake chip's bus).

    The IMU is initialised before this returns: PodDisconnected when nothing answers at the address,
    ImuNotFound when something other than an ICM-45686 does."""
    bus_number, address = parse_i2c_url(url)
    if bus is None:
        import smbus2

        try:
            bus = smbus2.SMBus(bus_number)
        except OSError as err:
            raise PodDisconnected(f"{url}: cannot open /dev/i2c-{bus_number}: {err}") from err
    settings = settings or I2cPodSettings()
    imu = Icm45686(bus, address, Icm45686Config(odr_hz=settings.fusion_rate_hz))
    pod = I2cPod(imu, serial_for(bus_number, address), settings)
    try:
        pod.imu_who_am_i = imu.init()
    except ImuBusError as err:
        getattr(bus, "close", lambda: None)()
        raise PodDisconnected(f"{url}: no ICM-45686 answers: {err}") from err
    except ImuError:
        getattr(bus, "close", lambda: None)()
        raise
    pod.mark_initialised()
    return I2cPodTransport(url, pod, bus)

"""Launch simulated pods: real `pod-sim` subprocesses (the pod firmware's own pod-core on the host).

Each `SimPod` owns one `pod-sim --port PORT ...` process, reads its `LISTENING <port>` line, and exposes
the URL the transports open (`sim://127.0.0.1:PORT`). `kill()` is a SIGKILL (a pod yanked off the bus),
`restart()` brings the same pod back on the same port with the same serial (a fresh boot: seq and pod
clock start again at 0), `stop()` ends it politely. `start_sim_pods(n, **options)` starts `n` pods with
distinct, deterministic serials on the six body sites in PROTOCOL.md order.

Build the binary with `cd firmware && cargo build --release -p pod-sim` (found via `edge.paths`).
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import IO

from edge.paths import pod_sim_binary
from edge.pods.errors import PodError
from edge.pods.protocol import BodyLocation

BUILD_HINT = "build it with `cd firmware && cargo build --release -p pod-sim` (or set SIPOSE_POD_SIM)"
LISTEN_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 3.0
MOTIONS = ("walk", "still")

# PROTOCOL.md order of the six body sites; pods beyond the sixth start unassigned.
DEFAULT_LOCATIONS: tuple[BodyLocation, ...] = (
    BodyLocation.PELVIS,
    BodyLocation.HEAD,
    BodyLocation.LEFT_FOREARM,
    BodyLocation.RIGHT_FOREARM,
    BodyLocation.LEFT_LOWER_LEG,
    BodyLocation.RIGHT_LOWER_LEG,
)
# The simulator's serials: "SP" (0x5350) then a counter, as `sipose pods list --sim N` numbers them.
SERIAL_BASE = 0x5350_0000_0000_0000


class SimulatorError(PodError):
    """A pod simulator could not be started (binary missing, bad option, no LISTENING line)."""


def default_serial(index: int) -> str:
    """The serial of the `index`-th (0-based) default simulated pod: 16 upper-case hex digits."""
    return f"{SERIAL_BASE + index + 1:016X}"


def default_location(index: int) -> BodyLocation:
    """The body site of the `index`-th default simulated pod."""
    return DEFAULT_LOCATIONS[index] if index < len(DEFAULT_LOCATIONS) else BodyLocation.UNASSIGNED


def require_binary() -> Path:
    """The pod-sim binary, or a SimulatorError telling how to build it."""
    binary = pod_sim_binary()
    if binary is None:
        raise SimulatorError(f"the pod simulator binary pod-sim was not found; {BUILD_HINT}")
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise SimulatorError(f"the pod simulator {binary} is missing or not executable; {BUILD_HINT}")
    return binary


def _location_name(location: BodyLocation | str | None) -> str | None:
    if location is None:
        return None
    if isinstance(location, BodyLocation):
        return location.name.lower()
    name = location.strip().lower().replace("-", "_")
    if name.upper() not in BodyLocation.__members__:
        known = ", ".join(m.lower() for m in BodyLocation.__members__)
        raise SimulatorError(f"unknown body location {location!r}; expected one of {known}")
    return name


def _probability(name: str, value: float) -> float:
    if not 0.0 <= value <= 1.0:
        raise SimulatorError(f"{name}={value!r} is not a probability in [0, 1]")
    return value


class SimPod:
    """One simulated pod process. Options mirror the `pod-sim` flags (see `firmware/pod-sim/README.md`)."""

    def __init__(
        self,
        serial: str | None = None,
        location: BodyLocation | str | None = None,
        *,
        port: int = 0,
        motion: str | Path = "walk",
        clock_ppm: float = 0.0,
        jitter_us: float = 0.0,
        drop_prob: float = 0.0,
        corrupt_prob: float = 0.0,
        delay_prob: float = 0.0,
        i2c_error_prob: float = 0.0,
        disconnect_after_s: float | None = None,
        boot_at_ns: int | None = None,
        truth_log: Path | str | None = None,
        seed: int | None = None,
        bootloader_dir: Path | str | None = None,
        flash: Path | str | None = None,
        fw_version: str | None = None,
    ) -> None:
        self.serial = (serial or default_serial(0)).upper()
        if len(self.serial) != 16 or any(c not in "0123456789ABCDEF" for c in self.serial):
            raise SimulatorError(f"serial {serial!r} is not 16 hexadecimal digits (e.g. 5350000000000001)")
        self.location = _location_name(location)
        if not 0 <= port <= 65535:
            raise SimulatorError(f"port {port!r} is not a TCP port (0..65535, 0 = any free one)")
        self.port = port
        if isinstance(motion, str) and motion not in MOTIONS and not Path(motion).is_file():
            raise SimulatorError(f"motion {motion!r} is neither one of {MOTIONS} nor a raw CSV file")
        self.truth_log = Path(truth_log) if truth_log is not None else None
        self._args: list[str] = ["--serial", self.serial, "--motion", str(motion)]
        if self.location is not None:
            self._args += ["--location", self.location]
        self._args += ["--clock-ppm", repr(float(clock_ppm)), "--jitter-us", repr(float(jitter_us))]
        self._args += ["--drop-prob", repr(_probability("drop_prob", drop_prob))]
        self._args += ["--corrupt-prob", repr(_probability("corrupt_prob", corrupt_prob))]
        self._args += ["--delay-prob", repr(_probability("delay_prob", delay_prob))]
        self._args += ["--i2c-error-prob", repr(_probability("i2c_error_prob", i2c_error_prob))]
        optional: dict[str, object | None] = {
            "--disconnect-after-s": disconnect_after_s,
            "--boot-at-ns": boot_at_ns,  # CLOCK_MONOTONIC = time.monotonic_ns() here
            "--truth-log": self.truth_log,
            "--seed": seed,
            "--bootloader-dir": bootloader_dir,
            "--flash": flash,
            "--fw-version": fw_version,
        }
        for flag, value in optional.items():
            if value is not None:
                self._args += [flag, str(value)]
        self._proc: subprocess.Popen[bytes] | None = None
        self._stderr: IO[bytes] | None = None

    # --- lifecycle -----------------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """`sim://127.0.0.1:PORT`, valid once started."""
        if self.port == 0:
            raise SimulatorError("the simulated pod has not been started yet, so it has no port")
        return f"sim://127.0.0.1:{self.port}"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def is_running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> SimPod:
        """Starts the process (on `port`, 0 = a free one) and waits for its LISTENING line."""
        if self.is_running():
            raise SimulatorError(f"simulated pod {self.serial} is already running (pid {self.pid})")
        if self._proc is None and self.truth_log is not None:
            # pod-sim appends (so a restart continues the log); a new SimPod starts a new one.
            self.truth_log.unlink(missing_ok=True)
        binary = require_binary()
        self._close_stderr()
        self._stderr = tempfile.TemporaryFile(prefix="pod-sim-", suffix=".log")
        cmd = [str(binary), "--port", str(self.port), *self._args]
        try:
            self._proc = subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=self._stderr, stdin=subprocess.DEVNULL
            )
        except OSError as exc:
            raise SimulatorError(f"cannot run {binary}: {exc}; {BUILD_HINT}") from exc
        self.port = self._read_listening_port(cmd)
        return self

    def _read_listening_port(self, cmd: list[str]) -> int:
        assert self._proc is not None and self._proc.stdout is not None
        out = self._proc.stdout
        deadline = time.monotonic() + LISTEN_TIMEOUT_S
        line = b""
        while not line.endswith(b"\n"):
            left_s = deadline - time.monotonic()
            ready, _, _ = select.select([out], [], [], max(left_s, 0.0))
            if not ready:
                self.kill()
                raise SimulatorError(f"pod-sim printed no LISTENING line within {LISTEN_TIMEOUT_S} s: {cmd}")
            chunk = os.read(out.fileno(), 1)
            if not chunk:
                self._proc.wait()
                raise SimulatorError(
                    f"pod-sim exited with status {self._proc.returncode} before listening: "
                    f"{self.stderr_text().strip() or '(no output)'}; command: {' '.join(cmd)}"
                )
            line += chunk
        words = line.decode("ascii", "replace").split()
        if len(words) != 2 or words[0] != "LISTENING" or not words[1].isdigit():
            self.kill()
            raise SimulatorError(f"pod-sim's first line was {line!r}, expected 'LISTENING <port>'")
        return int(words[1])

    def stderr_text(self) -> str:
        """What the simulator wrote on stderr so far (its log)."""
        if self._stderr is None:
            return ""
        self._stderr.seek(0)
        text = self._stderr.read().decode("utf-8", "replace")
        self._stderr.seek(0, os.SEEK_END)
        return text

    def kill(self) -> None:
        """SIGKILL: the pod vanishes mid-stream, like a cable pulled out."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGKILL)
        self._reap()

    def stop(self) -> None:
        """SIGTERM, then SIGKILL if it does not exit within a few seconds."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
        self._reap()
        self._close_stderr()

    def restart(self) -> SimPod:
        """Kills the process if it still runs and boots the same pod again on the same port and serial."""
        self.kill()
        return self.start()

    def _reap(self) -> None:
        if self._proc is not None:
            self._proc.wait()
            if self._proc.stdout is not None:
                self._proc.stdout.close()

    def _close_stderr(self) -> None:
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def __enter__(self) -> SimPod:
        return self if self.is_running() else self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self.is_running() else "stopped"
        return f"SimPod(serial={self.serial}, location={self.location}, port={self.port}, {state})"


def start_simulator(**options: object) -> SimPod:
    """Starts one simulated pod with `SimPod` options; returns it running."""
    return SimPod(**options).start()  # type: ignore[arg-type]


def start_sim_pods(n: int, truth_log_dir: Path | str | None = None, **options: object) -> list[SimPod]:
    """Starts `n` pods: serials `default_serial(i)`, locations the six body sites in PROTOCOL.md order,
    every other option (faults, motion, clock error) shared. With `truth_log_dir`, pod i logs its true
    sample times to `truth_log_dir/truth-<serial>.csv`. On a failure, the pods already started are stopped.
    """
    if n < 0:
        raise SimulatorError(f"cannot start {n} pods")
    if "serial" in options or "port" in options:
        raise SimulatorError("start_sim_pods chooses serials and ports itself; use SimPod for one pod")
    pods: list[SimPod] = []
    try:
        for i in range(n):
            per_pod = dict(options)
            if i < len(DEFAULT_LOCATIONS):
                per_pod.setdefault("location", default_location(i))
            serial = default_serial(i)
            if truth_log_dir is not None:
                per_pod["truth_log"] = Path(truth_log_dir) / f"truth-{serial}.csv"
            pods.append(SimPod(serial, **per_pod).start())  # type: ignore[arg-type]
    except BaseException:
        for pod in pods:
            pod.stop()
        raise
    return pods


def read_truth_log(path: Path | str) -> dict[int, int]:
    """seq -> t_host_ns (CLOCK_MONOTONIC when the simulated IMU took the sample) from a `--truth-log` file.

    A restarted pod appends to its log with seq starting over; read such a log per boot, not whole.
    """
    import numpy as np

    rows = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.int64, ndmin=2)
    return {int(seq): int(t_host_ns) for seq, _t_pod_us, t_host_ns in rows}

"""A pod over a byte stream with the COBS serial framing: a tty (`serial://`) or the simulator (`sim://`).

URL forms:
  serial:///dev/ttyACM0        a UART or USB CDC port (baud rate is irrelevant for CDC; UART runs 921600)
  sim://127.0.0.1:PORT         the pod simulator's TCP port, opened with pyserial's `socket://`

The port's input side is read by whichever caller needs data (no thread of its own): one caller at a time
reads, decodes the frames and files input reports and feature answers in two separate buffers, and the
others wait for what it files. So a GET_FEATURE answer is never lost among samples, samples keep flowing
while a command waits, and a report reaches `read_report` with no hand-over between threads (the manager's
reader thread reads the port itself: one thread wake per report instead of two). Writes happen on the
caller's thread.
"""

from __future__ import annotations

import collections
import threading
import time

import serial
from serial.tools import list_ports

from edge.pods.errors import PodDisconnected, PodError, PodTimeout
from edge.pods.framing import DELIMITER, Channel, FrameDecoder, encode_frame
from edge.pods.protocol import POD_USB_PID, POD_USB_VID, REPORT_SIZE
from edge.pods.transport import PodEndpoint, PodTransport, split_url

UART_BAUD = 921_600
FEATURE_TIMEOUT_S = 1.0
# Ten seconds of samples at 200 Hz: a caller that stalls longer loses the oldest, counted in overrun_count.
INPUT_BUFFER_REPORTS = 2000
_READ_POLL_S = 0.05
_DRAIN_SIZE = 65536


class SerialPodTransport(PodTransport):
    """PodTransport over any pyserial URL speaking the serial framing."""

    def __init__(self, url: str, port_url: str, feature_timeout_s: float = FEATURE_TIMEOUT_S) -> None:
        self.url = url
        self.feature_timeout_s = feature_timeout_s
        self.overrun_count = 0
        try:
            self._port = serial.serial_for_url(port_url, baudrate=UART_BAUD, timeout=_READ_POLL_S)
        except (serial.SerialException, OSError, ValueError) as err:
            raise PodError(f"cannot open pod {url!r}: {err}") from err
        # pyserial's socket:// reports in_waiting as 0 or 1, so there a non-blocking read drains the socket.
        self._drain_nonblocking = port_url.startswith("socket://")
        self._decoder = FrameDecoder()
        self._inputs: collections.deque[bytes] = collections.deque()
        self._features: collections.deque[bytes] = collections.deque()
        self._cond = threading.Condition()
        self._write_lock = threading.Lock()
        self._feature_lock = threading.Lock()  # one GET_FEATURE in flight, so answers pair with requests
        self._gone: str | None = None  # why the link is gone, once it is
        self._closing = False
        self._reading = False  # a caller is reading the port (the others wait on _cond)
        self._port_timeout_s = _READ_POLL_S

    @property
    def bad_frame_count(self) -> int:
        return self._decoder.bad_frame_count

    # --- reading the port ------------------------------------------------------------------------------

    def _wait_or_read(self, deadline_s: float) -> None:
        """Called with _cond held and nothing yet for the caller: read the port once (up to one poll period,
        at most until `deadline_s`) if no other caller is reading it, else wait for what that one files."""
        remaining_s = deadline_s - time.monotonic()
        if remaining_s <= 0:
            return
        if self._reading:
            self._cond.wait(remaining_s)
            return
        self._reading = True
        self._cond.release()
        try:
            chunk = self._read_available(min(remaining_s, _READ_POLL_S))
            frames = self._decoder.feed(chunk) if chunk else []
        except (serial.SerialException, OSError, TypeError, AttributeError) as err:
            # TypeError/AttributeError: pyserial's internals after a concurrent close of the fd.
            frames, lost = [], f"link lost: {err}" if not self._closing else "closed"
        else:
            lost = None
        finally:
            self._cond.acquire()
            self._reading = False
        self._file(frames)
        if lost is not None and self._gone is None:
            self._gone = lost
        self._cond.notify_all()

    def _read_available(self, timeout_s: float) -> bytes:
        """Wait up to `timeout_s` for a byte, then take everything already received, unbatched."""
        if timeout_s != self._port_timeout_s:
            self._port.timeout = self._port_timeout_s = timeout_s
        chunk = self._port.read(1)
        if not chunk:
            return chunk
        if self._drain_nonblocking:
            self._port.timeout = self._port_timeout_s = 0
            return chunk + self._port.read(_DRAIN_SIZE)
        waiting = self._port.in_waiting
        return chunk + self._port.read(waiting) if waiting else chunk

    def _file(self, frames: list[tuple[Channel, bytes]]) -> None:
        """File decoded frames (caller holds _cond)."""
        for channel, body in frames:
            if channel == Channel.INPUT:
                if len(self._inputs) >= INPUT_BUFFER_REPORTS:
                    self._inputs.popleft()
                    self.overrun_count += 1
                self._inputs.append(body)
            elif channel == Channel.FEATURE:
                self._features.append(body)
            # GET_FEATURE / SET_FEATURE are host -> pod; a pod never sends them, so ignore them.

    def _mark_gone(self, why: str) -> None:
        with self._cond:
            if self._gone is None:
                self._gone = why
            self._cond.notify_all()

    # --- PodTransport ----------------------------------------------------------------------------------

    def read_report(self, timeout_s: float) -> bytes | None:
        deadline_s = time.monotonic() + timeout_s
        with self._cond:
            while not self._inputs:
                # Reports already received are delivered before the disconnect is.
                self._raise_if_gone()
                if time.monotonic() >= deadline_s:
                    return None
                self._wait_or_read(deadline_s)
            return self._inputs.popleft()

    def get_feature(self, report_id: int) -> bytes:
        with self._feature_lock:
            with self._cond:
                self._raise_if_gone()
                # A late answer to an earlier, timed-out request must not be taken for this one.
                self._features.clear()
            self._write(encode_frame(Channel.GET_FEATURE, bytes([report_id])))
            deadline_s = time.monotonic() + self.feature_timeout_s
            with self._cond:
                while True:
                    while self._features:
                        answer = self._features.popleft()
                        if answer[0] == report_id:
                            return answer
                    self._raise_if_gone()
                    if time.monotonic() >= deadline_s:
                        raise PodTimeout(
                            f"pod {self.url!r} did not answer GET_FEATURE 0x{report_id:02X} "
                            f"within {self.feature_timeout_s} s"
                        )
                    self._wait_or_read(deadline_s)

    def set_feature(self, report: bytes) -> None:
        if len(report) != REPORT_SIZE:
            raise ValueError(f"a feature report is {REPORT_SIZE} bytes, got {len(report)}")
        with self._cond:
            self._raise_if_gone()
        self._write(encode_frame(Channel.SET_FEATURE, report))

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        # A caller reading the port returns within one poll period; wait for it before closing the port.
        deadline_s = time.monotonic() + 5 * _READ_POLL_S + 1.0
        with self._cond:
            while self._reading and time.monotonic() < deadline_s:
                self._cond.wait(_READ_POLL_S)
        self._port.close()
        self._mark_gone("closed")

    # --- helpers ---------------------------------------------------------------------------------------

    def _raise_if_gone(self) -> None:
        if self._gone is not None:
            raise PodDisconnected(f"pod {self.url!r}: {self._gone}")

    def _write(self, frame: bytes) -> None:
        with self._write_lock:
            try:
                # A leading delimiter ends whatever partial frame the pod may hold (a tty echoes the pod's
                # bytes back to it until pyserial has set raw mode), so this frame is never glued to junk.
                self._port.write(bytes([DELIMITER]) + frame)
                self._port.flush()
            except (serial.SerialException, OSError) as err:
                self._mark_gone(f"write failed: {err}")
                raise PodDisconnected(f"pod {self.url!r}: write failed: {err}") from err


def port_url_of(url: str) -> str:
    """The pyserial URL behind a pod URL: `serial:///dev/ttyACM0` -> `/dev/ttyACM0`, sim -> `socket://`."""
    scheme, rest = split_url(url)
    if scheme == "serial":
        return rest
    if scheme == "sim":
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise PodError(f"simulator URL {url!r} must be sim://HOST:PORT")
        return f"socket://{host}:{port}"
    raise PodError(f"{url!r} is not a serial or simulator URL")


def open_serial_pod(url: str, feature_timeout_s: float = FEATURE_TIMEOUT_S) -> SerialPodTransport:
    return SerialPodTransport(url, port_url_of(url), feature_timeout_s=feature_timeout_s)


def enumerate_serial_pods() -> list[PodEndpoint]:
    """USB serial ports that carry the pod's VID/PID; [] when none."""
    endpoints = []
    for port in list_ports.comports():
        if port.vid == POD_USB_VID and port.pid == POD_USB_PID:
            endpoints.append(
                PodEndpoint(
                    url=f"serial://{port.device}",
                    serial=(port.serial_number or "").upper(),
                    product=port.product or "",
                    kind="serial",
                )
            )
    return endpoints

"""The one interface every pod link implements, and `open_pod(url)` / `enumerate_pods()` over all of them.

URL schemes (one module each, imported when used, like pyserial's `serial_for_url`):
  hidraw:///dev/hidraw3        Linux hidraw backend of hidapi           -> transport_hid
  hid://<hidapi path>          libusb backend of hidapi                 -> transport_hid
  serial:///dev/ttyACM0        the serial framing over a tty             -> transport_serial
  sim://127.0.0.1:PORT         the simulator: serial framing over TCP   -> transport_serial
  i2c://BUS/ADDR               an ICM-45686 on the edge computer's bus  -> transport_i2c
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from types import TracebackType

from edge.pods.errors import PodError

SCHEMES = ("hidraw", "hid", "serial", "sim", "i2c")


class PodTransport(abc.ABC):
    """A link to one pod carrying 64-byte reports: input reports in, feature reports both ways.

    Blocking semantics: `read_report` waits at most `timeout_s` and returns None on timeout;
    `get_feature` waits for the pod's answer up to the transport's feature timeout and raises PodTimeout.
    Any method raises PodDisconnected once the pod or its link is gone.
    """

    url: str

    @abc.abstractmethod
    def read_report(self, timeout_s: float) -> bytes | None:
        """The next 64-byte input report, or None after `timeout_s` without one."""

    @abc.abstractmethod
    def get_feature(self, report_id: int) -> bytes:
        """GET_REPORT(feature): the pod's 64-byte feature report `report_id`."""

    @abc.abstractmethod
    def set_feature(self, report: bytes) -> None:
        """SET_REPORT(feature): send a 64-byte feature report (its first byte is the report id)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the link; idempotent."""

    @property
    def bad_frame_count(self) -> int:
        """Frames the link itself dropped as broken (serial framing); 0 where the link has no framing."""
        return 0

    def __enter__(self) -> PodTransport:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.url!r})"


@dataclass(frozen=True)
class PodEndpoint:
    """A pod found by enumeration; `open_pod(endpoint.url)` opens it."""

    url: str
    serial: str  # the USB serial string: the chip's unique id, 16 upper-case hex digits ("" if unknown)
    product: str
    kind: str  # the URL scheme: "hidraw", "hid", "serial"


def split_url(url: str) -> tuple[str, str]:
    """`scheme://rest` -> (scheme, rest); PodError names the URL and the known schemes."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in SCHEMES:
        raise PodError(f"pod URL {url!r} must start with one of {', '.join(s + '://' for s in SCHEMES)}")
    if not rest:
        raise PodError(f"pod URL {url!r} names no device")
    return scheme, rest


def open_pod(url: str) -> PodTransport:
    """Open the pod at `url`, choosing the transport by scheme (see the module header)."""
    scheme, _ = split_url(url)
    if scheme in ("hidraw", "hid"):
        from edge.pods import transport_hid

        return transport_hid.open_hid_pod(url)
    if scheme in ("serial", "sim"):
        from edge.pods import transport_serial

        return transport_serial.open_serial_pod(url)
    from edge.pods import transport_i2c

    return transport_i2c.open_i2c_pod(url)


def enumerate_pods() -> list[PodEndpoint]:
    """Every pod attached over USB (HID, then serial), one endpoint per pod serial; [] when none."""
    from edge.pods import transport_hid, transport_serial

    endpoints: list[PodEndpoint] = []
    seen_serials: set[str] = set()
    for endpoint in transport_hid.enumerate_hid_pods() + transport_serial.enumerate_serial_pods():
        # hidraw and libusb list the same device twice; keep the first (hidraw is listed first).
        if endpoint.serial and endpoint.serial in seen_serials:
            continue
        seen_serials.add(endpoint.serial)
        endpoints.append(endpoint)
    return endpoints

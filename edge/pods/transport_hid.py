"""A pod over USB HID through hidapi: the Linux `hidraw` backend or the `libusb` backend, one class for both.

URL forms:
  hidraw:///dev/hidraw3        hidapi's `hidraw` module (the usual choice on Linux/Jetson, with a udev rule)
  hid://<hidapi path>          hidapi's `hid` module (libusb), path as `hid.enumerate()` gives it (1-1.2:1.0)

Both modules expose the same `device` API, so the backend is only a choice of module. Reports carry their
report id as the first byte in both directions (numbered reports), so every buffer is exactly 64 bytes.
"""

from __future__ import annotations

import logging
import threading
from types import ModuleType
from typing import Any

from edge.pods.errors import PodDisconnected, PodError
from edge.pods.protocol import POD_USB_PID, POD_USB_VID, REPORT_SIZE
from edge.pods.transport import PodEndpoint, PodTransport, split_url

log = logging.getLogger(__name__)

POD_USAGE_PAGE = 0xFF00
# hid_read_timeout with 0 ms would not wait at all; hidapi's Python binding treats 0 as "block forever".
_MIN_READ_TIMEOUT_MS = 1


def _backend(scheme: str) -> ModuleType:
    """The hidapi module of a URL scheme, imported on use so that serial-only hosts need no hidapi."""
    try:
        if scheme == "hidraw":
            import hidraw

            return hidraw
        import hid

        return hid
    except ImportError as err:
        raise PodError(f"the hidapi package (module {scheme!r}) is not installed: {err}") from err


class HidPodTransport(PodTransport):
    """PodTransport over one hidapi device (either backend)."""

    def __init__(self, url: str) -> None:
        self.url = url
        scheme, path = split_url(url)
        self._path = path
        backend = _backend(scheme)
        self._device: Any = backend.device()
        try:
            self._device.open_path(path.encode())
        except (OSError, ValueError) as err:
            raise PodError(f"cannot open HID pod {path!r} ({url}): {err}") from err
        self._feature_lock = threading.Lock()
        self._closed = False

    def read_report(self, timeout_s: float) -> bytes | None:
        timeout_ms = max(_MIN_READ_TIMEOUT_MS, round(timeout_s * 1000))
        try:
            data = self._device.read(REPORT_SIZE, timeout_ms)
        except (OSError, ValueError) as err:
            raise PodDisconnected(f"HID pod {self._path!r}: read failed: {err}") from err
        if not data:
            return None
        return bytes(data)

    def get_feature(self, report_id: int) -> bytes:
        with self._feature_lock:
            try:
                data = self._device.get_feature_report(report_id, REPORT_SIZE)
            except (OSError, ValueError) as err:
                raise PodDisconnected(
                    f"HID pod {self._path!r}: GET_REPORT(feature 0x{report_id:02X}) failed: {err}"
                ) from err
        return bytes(data)

    def set_feature(self, report: bytes) -> None:
        if len(report) != REPORT_SIZE:
            raise ValueError(f"a feature report is {REPORT_SIZE} bytes, got {len(report)}")
        with self._feature_lock:
            try:
                sent = self._device.send_feature_report(bytes(report))
            except (OSError, ValueError) as err:
                raise PodDisconnected(f"HID pod {self._path!r}: SET_REPORT(feature) failed: {err}") from err
        if sent < 0:
            raise PodDisconnected(f"HID pod {self._path!r}: SET_REPORT(feature) failed ({sent})")

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._device.close()


def open_hid_pod(url: str) -> HidPodTransport:
    return HidPodTransport(url)


def enumerate_hid_pods(schemes: tuple[str, ...] = ("hidraw", "hid")) -> list[PodEndpoint]:
    """Pods visible to each hidapi backend (hidraw first); [] when none, or when hidapi is missing."""
    endpoints: list[PodEndpoint] = []
    for scheme in schemes:
        try:
            backend = _backend(scheme)
        except PodError as exc:
            log.debug("not enumerating %s:// pods: %s", scheme, exc)
            continue
        for info in backend.enumerate(POD_USB_VID, POD_USB_PID):
            # Some backends cannot read the report descriptor and say 0; the VID/PID pair is ours anyway.
            if info.get("usage_page", 0) not in (POD_USAGE_PAGE, 0):
                continue
            path = info["path"].decode() if isinstance(info["path"], bytes) else str(info["path"])
            endpoints.append(
                PodEndpoint(
                    url=f"{scheme}://{path}",
                    serial=(info.get("serial_number") or "").upper(),
                    product=info.get("product_string") or "",
                    kind=scheme,
                )
            )
    return endpoints

"""open_pod dispatch, enumeration, and the HID transport's behaviour where no pod is attached."""

from __future__ import annotations

import hid
import hidraw
import pytest

from edge.pods.errors import PodError
from edge.pods.transport import enumerate_pods, open_pod, split_url
from edge.pods.transport_hid import POD_USB_PID, POD_USB_VID, enumerate_hid_pods


def test_split_url() -> None:
    assert split_url("hidraw:///dev/hidraw3") == ("hidraw", "/dev/hidraw3")
    assert split_url("i2c://1/0x68") == ("i2c", "1/0x68")
    with pytest.raises(PodError, match="usb://"):
        split_url("usb://1")
    with pytest.raises(PodError, match="names no device"):
        split_url("hid://")


def _pods_attached() -> bool:
    return bool(hid.enumerate(POD_USB_VID, POD_USB_PID) or hidraw.enumerate(POD_USB_VID, POD_USB_PID))


@pytest.mark.skipif(_pods_attached(), reason="a real pod is plugged in; enumeration is not empty")
def test_enumeration_without_pods_is_empty() -> None:
    assert enumerate_hid_pods() == []
    assert enumerate_pods() == []


@pytest.mark.parametrize("url", ["hidraw:///dev/hidraw-sipose-missing", "hid:///dev/hidraw-sipose-missing"])
def test_opening_a_missing_hid_path_names_it(url: str) -> None:
    with pytest.raises(PodError, match="/dev/hidraw-sipose-missing"):
        open_pod(url)


def test_i2c_urls_go_to_the_i2c_transport() -> None:
    # The I2C transport is its own module; a bus that does not exist must fail as a PodError, not a crash.
    with pytest.raises(PodError):
        open_pod("i2c://250/0x68")

"""Flashing a pod over USB: reboot it into the RP2 ROM bootloader by command, copy the UF2, verify.

Steps, each with its own clear error:
1. validate the image (`edge.uf2.read_uf2`: block structure, family id, the embedded `SIPOSE_FW:x.y.z`
   version) and check its family suits the pod's hardware;
2. send REBOOT_BOOTLOADER; the pod's link goes away;
3. wait for the bootloader's mass-storage drive: a folder holding `INFO_UF2.TXT` (auto-mounted under
   /media/USER/RP2350 or /run/media/USER/..., or a folder the caller names; the simulator emulates it
   with `--bootloader-dir`);
4. copy the image there and fsync it (the bootloader flashes and resets when the last block lands);
5. wait for the same pod (by serial) to come back and check its INFO reports the image's version.
"""

from __future__ import annotations

import glob
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from edge.pods.client import PodClient
from edge.pods.errors import PodError
from edge.pods.protocol import Hardware, InfoReport
from edge.pods.transport import enumerate_pods, open_pod
from edge.uf2 import FAMILY_IDS, Uf2Error, read_uf2

BOOTLOADER_INFO_FILE = "INFO_UF2.TXT"
DEFAULT_MOUNT_PATTERNS = (
    "/media/*/RP2350",
    "/media/*/RPI-RP2",
    "/run/media/*/RP2350",
    "/run/media/*/RPI-RP2",
    "/run/media/*/*",
    "/media/*/*",
)
FAMILY_RP2040 = FAMILY_IDS["rp2040"]
FAMILY_RP2350_ARM_S = FAMILY_IDS["rp2350"]
# Which UF2 family ids each pod hardware boots; the simulator pretends to be either board.
FAMILIES_OF_HARDWARE = {
    Hardware.RP2350: (FAMILY_RP2350_ARM_S,),
    Hardware.RP2040: (FAMILY_RP2040,),
    Hardware.SIMULATOR: (FAMILY_RP2350_ARM_S, FAMILY_RP2040),
}
POLL_INTERVAL_S = 0.1


class FlashError(PodError):
    """Flashing failed; the message says at which step and what to check."""


@dataclass(frozen=True)
class FlashResult:
    serial: str
    old_version: tuple[int, int, int]
    new_version: tuple[int, int, int]
    drive: Path


Progress = Callable[[str], None]


def image_version(uf2_path: Path) -> tuple[tuple[int, int, int], int]:
    """(version, family id) of a UF2 image, validated by `edge.uf2`; FlashError when it is not usable."""
    try:
        image = read_uf2(uf2_path)
    except (Uf2Error, OSError) as exc:
        raise FlashError(f"{uf2_path} is not a valid pod image: {exc}") from None
    if image.firmware_version is None:
        raise FlashError(f"{uf2_path} carries no SIPOSE_FW version marker; is it a sipose pod image?")
    return image.firmware_version, image.family_id


def bootloader_drives(candidates: Sequence[str | Path]) -> list[Path]:
    """Existing folders among `candidates` (paths or glob patterns) that hold INFO_UF2.TXT."""
    found: list[Path] = []
    for candidate in candidates:
        for name in sorted(glob.glob(str(candidate))) or [str(candidate)]:
            path = Path(name)
            if (path / BOOTLOADER_INFO_FILE).is_file() and path not in found:
                found.append(path)
    return found


def wait_for_drive(candidates: Sequence[str | Path], present_before: list[Path], timeout_s: float) -> Path:
    """The bootloader drive that appears (preferring one not there before the reboot)."""
    deadline = time.monotonic() + timeout_s
    while True:
        drives = bootloader_drives(candidates)
        new = [d for d in drives if d not in present_before]
        if new:
            return new[0]
        if drives and time.monotonic() > deadline - timeout_s / 2:
            # A drive that was already mounted (e.g. a stale mount point) is taken only once nothing
            # new has shown up for half the timeout.
            return drives[0]
        if time.monotonic() >= deadline:
            where = ", ".join(str(c) for c in candidates)
            raise FlashError(
                f"no bootloader drive (a folder with {BOOTLOADER_INFO_FILE}) appeared within {timeout_s} s "
                f"in {where}; is the drive auto-mounted? Give its folder with --mount DIR"
            )
        time.sleep(POLL_INTERVAL_S)


def copy_image(uf2_path: Path, drive: Path) -> Path:
    """Copy the image onto the bootloader drive and force it out of the page cache."""
    target = drive / uf2_path.name
    data = uf2_path.read_bytes()
    try:
        fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    except OSError as exc:
        raise FlashError(f"cannot write to the bootloader drive {drive}: {exc}") from None
    try:
        view = memoryview(data)
        while view:
            written = os.write(fd, view)
            view = view[written:]
        try:
            os.fsync(fd)
        except OSError:
            # The bootloader resets the moment the last block lands, and the drive can vanish under the
            # final sync; whether the pod took the image is checked by its coming back with the version.
            pass
    except OSError as exc:
        raise FlashError(f"copying {uf2_path} to {drive} failed: {exc}") from None
    finally:
        try:
            os.close(fd)
        except OSError:
            pass  # the same vanishing drive as above; the copy's fate is judged the same way
    return target


def wait_for_pod(serial: str, url: str | None, timeout_s: float) -> InfoReport:
    """INFO of pod `serial` once it is back: at `url` (simulator, serial port) or wherever USB lists it."""
    deadline = time.monotonic() + timeout_s
    last_error = "not seen"
    while time.monotonic() < deadline:
        urls = [url] if url else []
        try:
            urls += [e.url for e in enumerate_pods() if e.serial == serial and e.url != url]
        except (PodError, OSError) as exc:
            last_error = str(exc)
        for candidate in urls:
            try:
                with open_pod(candidate) as transport:
                    info = PodClient(transport).info()
            except (PodError, OSError) as exc:
                last_error = str(exc)
                continue
            if info.serial == serial:
                return info
            last_error = f"{candidate} is pod {info.serial}, not {serial}"
        time.sleep(POLL_INTERVAL_S)
    raise FlashError(f"pod {serial} did not come back within {timeout_s} s after flashing ({last_error})")


def flash_pod(
    pod: PodClient | str,
    uf2_path: str | Path,
    mount_dir_candidates: Sequence[str | Path] | None = None,
    timeout_s: float = 30.0,
    progress: Progress | None = None,
) -> FlashResult:
    """Flash `uf2_path` onto the pod (a client, or a URL to open), and verify it runs the new version.

    `mount_dir_candidates` are folders or glob patterns where the bootloader drive may appear (default:
    the usual auto-mount places). `timeout_s` bounds each wait (drive, pod coming back).
    """
    say = progress or (lambda _text: None)
    uf2_path = Path(uf2_path)
    version, family = image_version(uf2_path)
    candidates = list(mount_dir_candidates) if mount_dir_candidates else list(DEFAULT_MOUNT_PATTERNS)
    if isinstance(pod, str):
        with open_pod(pod) as transport:
            return _flash(PodClient(transport), pod, uf2_path, version, family, candidates, timeout_s, say)
    return _flash(pod, pod.transport.url, uf2_path, version, family, candidates, timeout_s, say)


def _flash(
    client: PodClient,
    url: str,
    uf2_path: Path,
    version: tuple[int, int, int],
    family: int,
    candidates: list[str | Path],
    timeout_s: float,
    say: Progress,
) -> FlashResult:
    info = client.info()
    allowed = FAMILIES_OF_HARDWARE.get(info.hardware, ())
    if family not in allowed:
        raise FlashError(
            f"{uf2_path} is for UF2 family 0x{family:08X}, but pod {info.serial} is {info.hardware.name} "
            f"(expects {', '.join(f'0x{f:08X}' for f in allowed) or 'no UF2 image'})"
        )
    say(f"pod {info.serial}: firmware {_dotted(info.fw_version)} -> {_dotted(version)}")
    present_before = bootloader_drives(candidates)
    client.reboot_to_bootloader()
    client.transport.close()
    say("rebooted into the bootloader; waiting for its drive")
    drive = wait_for_drive(candidates, present_before, timeout_s)
    say(f"copying {uf2_path.name} to {drive}")
    copy_image(uf2_path, drive)
    say("waiting for the pod to come back")
    # Hardware pods re-enumerate under a new node; only scheme-addressed links keep their URL.
    stable_url = url if url.split("://", 1)[0] in ("sim", "serial", "i2c") else None
    back = wait_for_pod(info.serial, stable_url, timeout_s)
    if tuple(back.fw_version) != version:
        raise FlashError(
            f"pod {info.serial} came back with firmware {_dotted(back.fw_version)}, "
            f"expected {_dotted(version)} from {uf2_path}"
        )
    say(f"pod {info.serial} runs firmware {_dotted(version)}")
    return FlashResult(info.serial, tuple(info.fw_version), version, drive)  # type: ignore[arg-type]


def _dotted(version: Sequence[int]) -> str:
    return ".".join(str(v) for v in version)

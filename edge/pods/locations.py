"""Which pod (by serial) is strapped to which body location, persisted as JSON in the state folder.

File format (`<state_dir>/pods.json`), validated on load with errors that name the bad value:

    {"version": 1, "pods": {"E6614103E7452D2F": "pelvis", "E6614103E7452D30": "head"}}

A location belongs to at most one pod; assigning it to another pod moves it.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

from edge.paths import state_dir
from edge.pods.errors import PodError
from edge.pods.protocol import BodyLocation

LOCATIONS_FILE_NAME = "pods.json"
LOCATIONS_FILE_VERSION = 1
SERIAL_PATTERN = re.compile(r"^[0-9A-F]{16}$")


class LocationsError(PodError):
    """The locations file or a requested assignment is invalid."""


def default_locations_path() -> Path:
    return state_dir() / LOCATIONS_FILE_NAME


def normalise_serial(serial: str) -> str:
    """Upper-case and check a pod serial (16 hex digits, as in the USB serial string)."""
    text = serial.strip().upper()
    if not SERIAL_PATTERN.match(text):
        raise LocationsError(f"pod serial {serial!r} is not 16 hexadecimal digits (e.g. E6614103E7452D2F)")
    return text


def parse_location(text: str) -> BodyLocation:
    try:
        location = BodyLocation.parse(text)
    except ValueError as exc:
        raise LocationsError(str(exc)) from None
    if location is BodyLocation.UNASSIGNED:
        raise LocationsError(f"body location {text!r} cannot be assigned; use `forget` to unassign a pod")
    return location


class PodLocations:
    """The serial -> body location map; `load` / `save` round-trip it through the JSON file."""

    def __init__(self, by_serial: dict[str, BodyLocation] | None = None, path: Path | None = None) -> None:
        self.path = path or default_locations_path()
        self._by_serial: dict[str, BodyLocation] = {}
        for serial, location in (by_serial or {}).items():
            self.assign(serial, location)

    @classmethod
    def load(cls, path: Path | None = None) -> PodLocations:
        """Read the file; a missing file is an empty map, a malformed one raises LocationsError."""
        path = path or default_locations_path()
        if not path.exists():
            return cls(path=path)
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise LocationsError(f"cannot read pod locations file {path}: {exc}") from None
        if not isinstance(document, dict) or set(document) != {"version", "pods"}:
            raise LocationsError(
                f"{path}: expected an object with keys 'version' and 'pods', got {document!r}"
            )
        if document["version"] != LOCATIONS_FILE_VERSION:
            raise LocationsError(
                f"{path}: version {document['version']!r} is not supported, expected {LOCATIONS_FILE_VERSION}"
            )
        pods = document["pods"]
        if not isinstance(pods, dict):
            raise LocationsError(f"{path}: 'pods' must map serial -> location, got {pods!r}")
        locations = cls(path=path)
        for serial, name in pods.items():
            if not isinstance(name, str):
                raise LocationsError(f"{path}: location of pod {serial!r} must be a string, got {name!r}")
            try:
                displaced = locations.assign(serial, parse_location(name))
            except LocationsError as exc:
                raise LocationsError(f"{path}: {exc}") from None
            if displaced is not None:
                raise LocationsError(f"{path}: location {name!r} is given to both {displaced} and {serial}")
        return locations

    def save(self) -> None:
        """Write atomically (temp file + rename), so a crash never leaves half a file."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        document = {
            "version": LOCATIONS_FILE_VERSION,
            "pods": {serial: loc.name.lower() for serial, loc in sorted(self._by_serial.items())},
        }
        fd, tmp_name = tempfile.mkstemp(prefix=".pods.", suffix=".json", dir=self.path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as tmp:
            json.dump(document, tmp, indent=2)
            tmp.write("\n")
            tmp.flush()
            os.fsync(tmp.fileno())
        os.replace(tmp_name, self.path)

    def assign(self, serial: str, location: BodyLocation) -> str | None:
        """Give `location` to pod `serial`; returns the serial that had it before (now unassigned), if any."""
        serial = normalise_serial(serial)
        if not isinstance(location, BodyLocation) or location is BodyLocation.UNASSIGNED:
            raise LocationsError(f"cannot assign {location!r} to pod {serial}: not a body location")
        displaced = self.serial_at(location)
        if displaced == serial:
            return None
        if displaced is not None:
            del self._by_serial[displaced]
        self._by_serial[serial] = location
        return displaced

    def forget(self, serial: str) -> None:
        self._by_serial.pop(normalise_serial(serial), None)

    def location_of(self, serial: str) -> BodyLocation | None:
        return self._by_serial.get(serial.upper())

    def serial_at(self, location: BodyLocation) -> str | None:
        for serial, assigned in self._by_serial.items():
            if assigned is location:
                return serial
        return None

    def items(self) -> list[tuple[str, BodyLocation]]:
        return sorted(self._by_serial.items())

    def __len__(self) -> int:
        return len(self._by_serial)

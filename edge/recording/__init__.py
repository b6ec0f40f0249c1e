"""Field recording: the raw inputs and the pose, as MCAP files on the SD card (DESIGN.md "Recording").

`writer.Recorder` writes; `recover.recover_mcap` salvages a file whose writer was killed or whose disk
filled. Every error this package raises on purpose is a `RecordingError`.
"""

from __future__ import annotations

from pathlib import Path

from edge.errors import SiposeError


class RecordingError(SiposeError):
    """A recording could not be read, recovered or set up as asked."""


def default_recordings_dir() -> Path:
    """Where recordings go unless told otherwise: `<state dir>/recordings`."""
    from edge.paths import state_dir

    return state_dir() / "recordings"

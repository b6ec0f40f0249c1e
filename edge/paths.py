"""Where things live: the shared data folder, the firmware tree, the model artifacts, the per-user state.

Every environment variable the runtime reads is read here, once.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
FIRMWARE_DIR = REPO_ROOT / "firmware"


def shared_data_dir() -> Path:
    """The real mocap and IMU data (`SIPOSE_DATA`, default `../shared/data` beside the checkout)."""
    return Path(os.environ.get("SIPOSE_DATA", REPO_ROOT.parent / "shared" / "data"))


def state_dir() -> Path:
    """Per-user state: pod assignments, calibrations (`SIPOSE_STATE_DIR`, default ~/.config/sipose)."""
    default = Path(os.environ.get("XDG_CONFIG_HOME", Path.home() / ".config")) / "sipose"
    return Path(os.environ.get("SIPOSE_STATE_DIR", default))


def pod_sim_binary() -> Path | None:
    """The pod simulator: `SIPOSE_POD_SIM`, else `pod-sim` on PATH, else the firmware build tree."""
    import shutil

    explicit = os.environ.get("SIPOSE_POD_SIM")
    if explicit:
        return Path(explicit)
    found = shutil.which("pod-sim")
    if found:
        return Path(found)
    for profile in ("release", "debug"):
        candidate = FIRMWARE_DIR / "target" / profile / "pod-sim"
        if candidate.exists():
            return candidate
    return None


MODEL_DIR = REPO_ROOT / "models" / "artifacts"


def model_dir() -> Path:
    """The shipped fusion models (`NAME.onnx`, `NAME.int8.onnx`, `NAME.json`, `NAME.pt`):
    `SIPOSE_MODEL_DIR`, default `models/artifacts` in the tree."""
    return Path(os.environ.get("SIPOSE_MODEL_DIR", MODEL_DIR))

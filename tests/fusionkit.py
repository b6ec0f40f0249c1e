"""Tiny randomly initialised fusion models exported through models.export, for the runtime tests.

Real artifacts (NAME.onnx, NAME.int8.onnx, NAME.json, NAME.pt) written by the real exporter into a
temporary folder; torch (the `train` extra) is needed to make them, so callers `pytest.importorskip`.
"""

from __future__ import annotations

import json
from pathlib import Path

TINY_EMBD = 16
TINY_HIDDEN = 8


def fake_data_index(folder: Path) -> Path:
    """A minimal data-set index.json (what models.export hashes as the training data)."""
    folder.mkdir(parents=True, exist_ok=True)
    index = {
        "format_version": 1,
        "config_hash": "test",
        "files": {"t/a.npz": {"input_sha256": "0" * 64, "config_hash": "test", "frames": 60, "subject": "t"}},
    }
    (folder / "index.json").write_text(json.dumps(index))
    return folder


def export_tiny_model(out_dir: Path, name: str, use_shape: bool = True, seed: int = 0) -> dict:
    """Export a random SiposeNet (TINY_EMBD / TINY_HIDDEN) as model NAME into OUT_DIR; returns NAME.json."""
    import torch

    from models.export import export_model
    from models.model import ModelConfig, SiposeNet

    torch.manual_seed(seed)
    model = SiposeNet(ModelConfig(n_embd=TINY_EMBD, n_hidden=TINY_HIDDEN, use_shape=use_shape))
    work = Path(out_dir).parent / f"{Path(out_dir).name}-work-{name}"
    work.mkdir(parents=True, exist_ok=True)
    ckpt = work / "ckpt.pt"
    torch.save({**model.checkpoint_dict(), "step": 0}, ckpt)
    return export_model(ckpt, Path(out_dir), name, fake_data_index(work / "data"))

"""The data folders' `manifest.tsv`: per-file facts that BVH headers get wrong (fps above all).

A manifest lists files by path relative to the mocap root (`cmu_asfamc/16/16_15.bvh.gz`); it sits
either in that root or in one of its sub-folders. `find_entry` walks up from a BVH file to the
manifests above it and returns the row naming that file, or None for a BVH no manifest knows.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from edge.errors import SiposeError

MANIFEST_NAME = "manifest.tsv"
_REQUIRED_COLUMNS = ("file", "trial", "subject", "format", "frames", "fps")


class ManifestError(SiposeError):
    """A manifest.tsv is malformed."""


@dataclass(frozen=True)
class ManifestEntry:
    """One row of a manifest (the columns code uses; `description` is free text)."""

    path: Path  # absolute, resolved
    trial: str  # e.g. "16_15"
    subject: str  # e.g. "16"
    description: str
    format: str  # e.g. "cgspeed-MB" (see edge.mocap.joint_map.MANIFEST_FORMATS)
    frames: int  # as in the file's header, the T-pose frame included
    fps: float  # the true capture rate; wins over the header's Frame Time


@lru_cache(maxsize=64)
def read_manifest(manifest_path: Path) -> tuple[ManifestEntry, ...]:
    """All rows of one manifest.tsv (cached per path)."""
    base = manifest_path.parent
    with open(manifest_path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh, delimiter="\t")
        missing = [c for c in _REQUIRED_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ManifestError(f"{manifest_path}: columns {missing} missing; has {reader.fieldnames}")
        entries = []
        for line, row in enumerate(reader, start=2):
            rel = row["file"]
            # The path is relative to the mocap root: this folder, or its parent for a sub-folder manifest.
            candidates = [base / rel, base.parent / rel]
            path = next((c for c in candidates if c.exists()), candidates[0])
            try:
                frames, fps = int(row["frames"]), float(row["fps"])
            except (TypeError, ValueError):
                raise ManifestError(
                    f"{manifest_path}:{line}: frames {row['frames']!r} / fps {row['fps']!r} are not numbers"
                ) from None
            if not fps > 0:
                raise ManifestError(f"{manifest_path}:{line}: fps must be > 0, got {fps}")
            entries.append(
                ManifestEntry(
                    path.resolve(),
                    row["trial"],
                    row["subject"],
                    row.get("description") or "",
                    row["format"],
                    frames,
                    fps,
                )
            )
    return tuple(entries)


def find_entry(bvh_path: str | Path) -> ManifestEntry | None:
    """The manifest row for `bvh_path` from the nearest manifest.tsv above it that lists it, else None."""
    target = Path(bvh_path).resolve()
    for folder in target.parents:
        manifest = folder / MANIFEST_NAME
        if manifest.is_file():
            for entry in read_manifest(manifest):
                if entry.path == target:
                    return entry
    return None

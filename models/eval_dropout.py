"""The 2 s camera dropout test of the issue: TE during a 2 s camera dropout against TE with the camera.

    python -m models.eval_dropout --bvh DIR_OR_FILE ... [--report FILE.json]

For every file of at least `MIN_SECONDS`, the stereo condition is synthesised (edge.eval.synthesis, seed 0,
as `sipose eval`), then run twice per method: as it is, and with every keypoint confidence (and p_C, p_R)
zeroed for 2 s in the middle, as a real dropout delivers them. Reported per method: TE (cm) over the
dropout frames with the camera and without it, over all files' frames together, and their ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from edge.eval.harness import _inputs_for, find_bvh_files
from edge.eval.methods import get_method
from edge.eval.synthesis import SynthSettings, synthesize_session
from edge.mocap.retarget import load_motion

DROPOUT_S = 2.0
MIN_SECONDS = 4.0
METHODS = ("fusion", "no_shape", "camera_only", "imu_only")


def with_dropout(inputs, first: int, last: int):
    """The same EvalInputs with the camera out for frames [first, last)."""
    s = inputs.stereo
    conf = s.conf.copy()
    conf[first:last] = 0.0
    p_c, p_r = s.p_c_m.copy(), s.p_r_m.copy()
    p_c[first:last] = 0.0
    p_r[first:last] = 0.0
    dropped = s.camera_dropped.copy()
    dropped[first:last] = True
    stereo = dataclasses.replace(s, conf=conf, p_c_m=p_c, p_r_m=p_r, camera_dropped=dropped)
    return dataclasses.replace(inputs, stereo=stereo)


def evaluate_dropout(paths: list[str], methods: tuple[str, ...] = METHODS, seed: int = 0) -> dict:
    errors: dict[str, dict[str, list[np.ndarray]]] = {m: {"camera": [], "dropout": []} for m in methods}
    used = []
    for path, key in find_bvh_files(paths):
        motion = load_motion(path)
        if motion.n_frames < MIN_SECONDS * motion.fps:
            continue
        session = synthesize_session(motion, ("stereo",), seed, key, SynthSettings())
        inputs = _inputs_for(session, "stereo")
        mid, half = motion.n_frames // 2, int(round(0.5 * DROPOUT_S * motion.fps))
        first, last = mid - half, mid + half
        out = with_dropout(inputs, first, last)
        used.append(key)
        for name in methods:
            method = get_method(name)
            for label, inp in (("camera", inputs), ("dropout", out)):
                root = method.run(inp).root_pos_m
                err_cm = 100.0 * np.linalg.norm(root[first:last] - motion.root_pos_m[first:last], axis=1)
                errors[name][label].append(err_cm)
    rows = {}
    for name, e in errors.items():
        cam, drop = np.concatenate(e["camera"]), np.concatenate(e["dropout"])
        rows[name] = {
            "te_cm_camera": float(cam.mean()),
            "te_cm_dropout": float(drop.mean()),
            "ratio": float(drop.mean() / cam.mean()),
        }
    return {"dropout_s": DROPOUT_S, "files": used, "frames": int(len(used) * 2 * half), "methods": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--bvh", nargs="+", required=True)
    parser.add_argument("--report", type=Path, default=None)
    args = parser.parse_args(argv)
    report = evaluate_dropout(args.bvh)
    for name, row in report["methods"].items():
        print(f"{name:12s} TE during the 2 s: camera {row['te_cm_camera']:6.2f} cm, dropout "
              f"{row['te_cm_dropout']:6.2f} cm, ratio {row['ratio']:.2f}")  # fmt: skip
    print(f"{len(report['files'])} files, {report['frames']} dropout frames")
    if args.report is not None:
        args.report.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The camera-dropout harness: a 2 s, 5 s and 12 s camera dropout against the same frames with the camera.

    python -m models.eval_dropout --bvh DIR_OR_FILE ... [--seconds 2 5 12] [--report FILE.json]

For every file long enough for a dropout of d seconds (d + `MARGIN_S` before and after it, see
`dropout_window`), the stereo condition is synthesised (edge.eval.synthesis, seed 0, as `sipose eval`),
then run twice per method: as it is, and with every keypoint confidence (and p_C, p_R) zeroed for d seconds,
as a real dropout delivers them. Reported per duration and method, over all files' frames together:

- `te_cm_camera`, `te_cm_dropout`, `ratio`: TE (cm) over the dropout frames with the camera and without it;
- `max_step_error_cm`: the largest per-frame correction beyond the true motion, |dp_pred - dp_true| from
  one frame to the next, from the dropout's start to the file's end (the return included): a jump shows here;
- `max_below_floor_cm`: how far the lowest predicted foot joint went below the floor (edge.eval.harness.
  floor_height_m), over the same frames (0 when never).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from edge.body.fk import forward_kinematics
from edge.body.skeleton import FOOT_JOINTS
from edge.eval.harness import _inputs_for, find_bvh_files
from edge.eval.methods import get_method
from edge.eval.synthesis import SynthSettings, synthesize_session
from edge.mocap.retarget import load_motion

DROPOUT_SECONDS: tuple[float, ...] = (2.0, 5.0, 12.0)
MARGIN_S = 2.0  # camera time before the dropout (to settle) and after it (to return)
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


def dropout_window(n_frames: int, fps: float, seconds: float) -> tuple[int, int] | None:
    """Frames [first, last) of a `seconds` dropout in a file of n_frames: centred, with MARGIN_S of camera
    on both sides; None when the file is too short."""
    length, margin = int(round(seconds * fps)), int(round(MARGIN_S * fps))
    if n_frames < length + 2 * margin:
        return None
    first = (n_frames - length) // 2
    return first, first + length


def step_errors_cm(root_pred_m: np.ndarray, root_true_m: np.ndarray) -> np.ndarray:
    """(T-1,) per-frame correction beyond the true motion, cm: |(p[t] - p[t-1]) - (q[t] - q[t-1])|."""
    return 100.0 * np.linalg.norm(np.diff(root_pred_m, axis=0) - np.diff(root_true_m, axis=0), axis=1)


def below_floor_cm(rot_local: np.ndarray | None, root_m: np.ndarray, shape, floor_y_m: float | None) -> float:
    """How far (cm, >= 0) the lowest foot joint of the predicted pose went below the floor; 0 without a
    pose or a floor."""
    if rot_local is None or floor_y_m is None:
        return 0.0
    pos_m, _ = forward_kinematics(rot_local, shape, root_m)
    lowest = np.min(pos_m[:, list(FOOT_JOINTS), 1])
    return max(0.0, 100.0 * (floor_y_m - float(lowest)))


def evaluate_dropout(
    paths: list[str],
    methods: tuple[str, ...] = METHODS,
    seed: int = 0,
    seconds: tuple[float, ...] = DROPOUT_SECONDS,
) -> dict:
    empty = {"camera": [], "dropout": [], "steps": [], "below": []}
    errors = {d: {m: {k: list(v) for k, v in empty.items()} for m in methods} for d in seconds}
    used: dict[float, list[str]] = {d: [] for d in seconds}
    for path, key in find_bvh_files(paths):
        motion = load_motion(path)
        windows = {d: dropout_window(motion.n_frames, motion.fps, d) for d in seconds}
        if all(w is None for w in windows.values()):
            continue
        session = synthesize_session(motion, ("stereo",), seed, key, SynthSettings())
        inputs = _inputs_for(session, "stereo")
        truth = motion.root_pos_m
        for d, window in windows.items():
            if window is None:
                continue
            first, last = window
            out = with_dropout(inputs, first, last)
            used[d].append(key)
            for name in methods:
                method = get_method(name)
                e = errors[d][name]
                for label, inp in (("camera", inputs), ("dropout", out)):
                    pred = method.run(inp)
                    root = pred.root_pos_m
                    e[label].append(100.0 * np.linalg.norm(root[first:last] - truth[first:last], axis=1))
                    if label == "dropout":
                        e["steps"].append(step_errors_cm(root[first:], truth[first:]))
                        e["below"].append(below_floor_cm(
                            None if pred.rot_local is None else pred.rot_local[first:], root[first:],
                            motion.shape, inp.floor_y_m,
                        ))  # fmt: skip
    report: dict = {"seconds": list(seconds), "margin_s": MARGIN_S, "durations": {}}
    for d in seconds:
        rows = {}
        for name, e in errors[d].items():
            if not e["camera"]:
                continue
            cam, drop = np.concatenate(e["camera"]), np.concatenate(e["dropout"])
            rows[name] = {
                "te_cm_camera": float(cam.mean()),
                "te_cm_dropout": float(drop.mean()),
                "ratio": float(drop.mean() / cam.mean()),
                "max_step_error_cm": float(np.concatenate(e["steps"]).max()),
                "max_below_floor_cm": float(max(e["below"])),
            }
        report["durations"][f"{d:g}s"] = {
            "files": used[d],
            "frames": int(sum(len(c) for c in next(iter(errors[d].values()))["camera"])),
            "methods": rows,
        }
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--bvh", nargs="+", required=True)
    parser.add_argument("--seconds", nargs="+", type=float, default=list(DROPOUT_SECONDS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--report", type=Path, default=None)
    args = parser.parse_args(argv)
    report = evaluate_dropout(args.bvh, tuple(args.methods), seconds=tuple(args.seconds))
    for label, block in report["durations"].items():
        print(f"{label} dropout: {len(block['files'])} files, {block['frames']} dropout frames")
        for name, row in block["methods"].items():
            te = f"TE camera {row['te_cm_camera']:6.2f} cm, dropout {row['te_cm_dropout']:6.2f} cm"
            physics = f"max step error {row['max_step_error_cm']:.2f} cm, "
            physics += f"below floor {row['max_below_floor_cm']:.2f} cm"
            print(f"  {name:12s} {te}, ratio {row['ratio']:.2f}; {physics}")
    if args.report is not None:
        args.report.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""`sipose demo`: the kit's main job on simulated hardware, with nothing to plug in and nothing to download.

Six pod simulators (the firmware's own pod-core on the host, each with its own clock error and link
jitter) stream to the pod manager through the same transport, decoder and clock fit as real pods. The
demo ticks at the camera rate (60 Hz), resamples every pod to each tick, unplugs one pod halfway through
and plugs it back in, and at the end prints what a user would check first: samples delivered, gaps, the
clock fit against the simulators' true sample times, and how often a tick had all six pods. It writes
the 60 Hz IMU stream and a JSON summary to `--out`.

This is the pods stage of the pipeline (DESIGN.md's data flow); the later stages plug in behind it.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.pods.locations import PodLocations
from edge.pods.manager import ManagerSettings, PodManager
from edge.pods.protocol import BodyLocation
from edge.pods.simulator import SimPod, default_location, default_serial, read_truth_log

TICK_HZ = 60.0
# A tick is resampled this long after its time, so the pod sample after it has arrived (5 ms at 200 Hz
# plus link jitter); this is the pods' share of the pipeline's latency.
RESAMPLE_LAG_S = 0.012
# Per-pod clock errors (ppm) and link jitter: what cheap crystals and USB scheduling do to real pods.
CLOCK_PPM = (-80.0, -35.0, 0.0, 25.0, 60.0, 100.0)
JITTER_US = 500.0
UNPLUGGED_S = 1.0
WARMUP_S = 2.0  # the clock fit needs a moment before its drift estimate settles


@dataclass(frozen=True)
class PodSummary:
    serial: str
    location: str
    clock_ppm_true: float
    clock_ppm_fit: float
    samples: int
    missing_samples: int
    reconnects: int
    clock_error_max_ms: float | None
    clock_error_p99_ms: float | None


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = groups.add_parser("demo", help="run the kit on simulated pods (no hardware, no download)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument("--seconds", type=float, default=10.0, help="how long to capture (default 10)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from edge.cli import CliError

    if not args.seconds >= 4.0:
        raise CliError(f"--seconds {args.seconds} is too short: at least 4 s (warm-up, unplug, re-attach)")
    out_dir: Path = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    result = run_demo(out_dir, args.seconds)
    print(format_summary(result))
    return 0


def run_demo(out_dir: Path, seconds: float) -> dict:
    truth_dir = out_dir / "truth"
    truth_dir.mkdir(exist_ok=True)
    sims: list[SimPod] = []
    try:
        for i, ppm in enumerate(CLOCK_PPM):
            serial = default_serial(i)
            truth_log = truth_dir / f"truth-{serial}.csv"
            sim = SimPod(serial, default_location(i), clock_ppm=ppm, jitter_us=JITTER_US, truth_log=truth_log)
            sims.append(sim.start())
        unplugged = sims[-1]  # the right lower leg
        settings = ManagerSettings(urls=tuple(sim.url for sim in sims), scan_usb=False)
        with PodManager(settings, PodLocations()) as manager:
            if not manager.wait_for_pods(len(sims), timeout_s=5.0):
                raise RuntimeError("the simulated pods did not attach within 5 s")
            ticks = capture(manager, seconds, unplugged)
            stats = manager.stats()
            histories = {serial: manager.history(serial) for serial in stats}
    finally:
        for sim in sims:
            sim.stop()

    write_ticks_csv(out_dir / "imu_60hz.csv", ticks)
    pods = []
    for sim, ppm in zip(sims, CLOCK_PPM, strict=True):
        s = stats[sim.serial]
        errors_ms = None
        if sim is not unplugged:  # its truth log restarts its seq after the re-plug
            errors_ms = clock_errors_ms(histories[sim.serial], read_truth_log(sim.truth_log))
        pods.append(
            PodSummary(
                serial=sim.serial,
                location=s.location.name.lower(),
                clock_ppm_true=ppm,
                # The fit's drift is host time per pod time; the pod clock's own error is its negative.
                clock_ppm_fit=-s.clock_drift_ppm,
                samples=s.samples,
                missing_samples=s.missing_samples + s.reboot_missing_samples_est,
                reconnects=s.reconnects + s.reboots,
                clock_error_max_ms=None if errors_ms is None else float(np.max(errors_ms)),
                clock_error_p99_ms=None if errors_ms is None else float(np.percentile(errors_ms, 99)),
            )
        )
    valid = np.array([tick["valid"] for tick in ticks])  # (T, 6)
    result = {
        "seconds": seconds,
        "ticks": len(ticks),
        "tick_hz": TICK_HZ,
        "ticks_all_pods": int(np.sum(valid.all(axis=1))),
        "ticks_missing_pod": int(np.sum(~valid.all(axis=1))),
        "unplugged": {"serial": unplugged.serial, "seconds": UNPLUGGED_S},
        "pods": [pod.__dict__ for pod in pods],
        "imu_csv": str(out_dir / "imu_60hz.csv"),
    }
    (out_dir / "summary.json").write_text(json.dumps(result, indent=2))
    return result


def capture(manager: PodManager, seconds: float, unplugged: SimPod) -> list[dict]:
    """Tick at 60 Hz for `seconds`, resampling all pods to each tick; unplug one pod halfway."""
    locations = list(BodyLocation)[1:]
    period_s = 1.0 / TICK_HZ
    t_start = time.monotonic()
    unplug_at, replug_at = t_start + seconds / 2, t_start + seconds / 2 + UNPLUGGED_S
    ticks = []
    next_tick = t_start + period_s
    while next_tick < t_start + seconds:
        time.sleep(max(0.0, next_tick + RESAMPLE_LAG_S - time.monotonic()))
        if unplug_at is not None and next_tick >= unplug_at:
            unplugged.kill()
            unplug_at = None
        if replug_at is not None and next_tick >= replug_at:
            unplugged.restart()
            replug_at = None
        resampled = manager.samples_at(np.array([next_tick]))
        row = {"t_s": next_tick - t_start, "valid": [], "quat": [], "acc": []}
        for location in locations:
            r = resampled.get(location)
            ok = bool(r is not None and r.valid[0])
            row["valid"].append(ok)
            row["quat"].append(r.quat_world_from_sensor[0].tolist() if ok else [float("nan")] * 4)
            row["acc"].append(r.acc_world_mps2[0].tolist() if ok else [float("nan")] * 3)
        ticks.append(row)
        next_tick += period_s
    return ticks


def clock_errors_ms(history, truth_t_host_ns: dict[int, int]) -> np.ndarray:
    """|fitted - true| host time of every sample after the warm-up, in ms."""
    seqs = [i for i, seq in enumerate(history.seq.tolist()) if seq in truth_t_host_ns]
    t_true_s = np.array([truth_t_host_ns[int(history.seq[i])] * 1e-9 for i in seqs])
    t_fit_s = history.t_host_s[seqs]
    keep = t_true_s >= t_true_s[0] + WARMUP_S
    return np.abs(t_fit_s[keep] - t_true_s[keep]) * 1e3


def write_ticks_csv(path: Path, ticks: list[dict]) -> None:
    locations = [loc.name.lower() for loc in list(BodyLocation)[1:]]
    header = ["t_s"]
    for name in locations:
        header += [f"{name}_valid", *(f"{name}_q{c}" for c in "wxyz")]
        header += [f"{name}_acc_{c}_mps2" for c in "xyz"]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for tick in ticks:
            row = [f"{tick['t_s']:.6f}"]
            for ok, quat, acc in zip(tick["valid"], tick["quat"], tick["acc"], strict=True):
                row += [int(ok), *(f"{v:.6f}" for v in quat), *(f"{v:.4f}" for v in acc)]
            writer.writerow(row)


def format_summary(result: dict) -> str:
    lines = [
        f"sipose demo: six simulated pods, {result['seconds']:g} s, resampled to {result['tick_hz']:g} Hz",
        f"{'location':<16} {'serial':<16} {'ppm true':>8} {'ppm fit':>8} {'samples':>8} {'missing':>8} "
        f"{'re-att':>6} {'clock err max/p99 ms':>21}",
    ]
    for pod in result["pods"]:
        err = (
            f"{pod['clock_error_max_ms']:.3f} / {pod['clock_error_p99_ms']:.3f}"
            if pod["clock_error_max_ms"] is not None
            else "(unplugged pod)"
        )
        lines.append(
            f"{pod['location']:<16} {pod['serial']:<16} {pod['clock_ppm_true']:>8.1f} "
            f"{pod['clock_ppm_fit']:>8.1f} {pod['samples']:>8} {pod['missing_samples']:>8} "
            f"{pod['reconnects']:>6} {err:>21}"
        )
    lines.append(
        f"ticks: {result['ticks']}, all six pods at {result['ticks_all_pods']}, a pod missing at "
        f"{result['ticks_missing_pod']} (the {result['unplugged']['seconds']:g} s unplug of "
        f"{result['unplugged']['serial']} and its re-attach)"
    )
    lines.append(f"wrote {result['imu_csv']} and summary.json")
    return "\n".join(lines)

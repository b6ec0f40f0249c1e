"""`sipose bench`: time the fusion step (int8, fp32, torch eager) and the whole pipeline, write a JSON report.

    sipose bench --report FILE.json [--model NAME] [--model-dir DIR] [--steps N] [--warmup N]
                 [--seconds S] [--bvh FILE] [--no-torch]

The report layout is edge.bench's; a summary is printed on stdout.
"""

from __future__ import annotations

import argparse

from edge.cli import EXIT_OK, CliError


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from edge.bench import BenchSettings

    d = BenchSettings()
    p = groups.add_parser("bench", help="benchmark the fusion step and the per-frame pipeline")
    p.add_argument("--report", required=True, metavar="FILE.json", help="where to write the JSON report")
    p.add_argument(
        "--model", default=d.model_name, metavar="NAME", help=f"model name (default {d.model_name})"
    )
    p.add_argument("--model-dir", default=None, metavar="DIR", help="model folder (default: the shipped one)")
    p.add_argument("--steps", type=int, default=d.n_steps, help=f"timed steps (default {d.n_steps})")
    p.add_argument("--warmup", type=int, default=d.n_warmup, help=f"warm-up steps (default {d.n_warmup})")
    p.add_argument(
        "--seconds", type=float, default=d.pipeline_seconds, help="replayed sequence length, s (default 20)"
    )
    p.add_argument("--bvh", default=None, metavar="FILE", help="replay this BVH (default: a synthetic walk)")
    p.add_argument("--no-torch", action="store_true", help="skip the torch eager timing")
    p.add_argument(
        "--latency-seconds", type=float, default=d.latency_seconds,
        help=f"seconds of live session for the end-to-end latency (0: skip; default {d.latency_seconds:g})",
    )  # fmt: skip
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from edge.bench import BenchSettings, run_bench
    from edge.errors import SiposeError
    from edge.host import format_host, format_pod_clock_latency

    try:
        settings = BenchSettings(
            model_name=args.model,
            model_dir=args.model_dir,
            n_steps=args.steps,
            n_warmup=args.warmup,
            pipeline_seconds=args.seconds,
            bvh=args.bvh,
            torch=not args.no_torch,
            latency_seconds=args.latency_seconds,
        )
        report = run_bench(settings)
    except SiposeError as exc:
        raise CliError(str(exc)) from None
    out = Path(args.report)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    for name, row in report["step_us"].items():
        text = (
            "n/a (torch not installed)"
            if row is None
            else f"p50 {row['p50']:.1f} us, p99 {row['p99']:.1f} us"
        )
        print(f"step {name:5s}: {text}")
    print(f"pipeline: {report['pipeline_fps']:.0f} frames/s; peak RSS {report['peak_rss_mb']:.0f} MB")
    if report["latency_ms"] is not None:
        lat = report["latency_ms"]
        print(f"latency (last input in -> pose out): p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms")
        print(format_pod_clock_latency(lat["from_pod_clocks"]))
        print(format_host(lat["host"]))
    if report.get("replay") is not None:
        rep = report["replay"]
        speed = f"{rep['recorded_s']:.1f} s recorded in {rep['wall_s']:.2f} s = {rep['speed_x']:.1f}x"
        print(f"replay: {speed} real time")
    print(f"report: {out}")
    return EXIT_OK

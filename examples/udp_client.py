"""Receive sipose pose datagrams (edge/output/FORMAT.md) and print one line per frame.

    python examples/udp_client.py [--bind 127.0.0.1:9763] [--count N] [--timeout S]

Point the pipeline's `UdpPoseSender` (edge.output.udp) at the same address. Binary and JSON-line
datagrams are both understood; anything else is reported on stderr and skipped. Port 0 binds a free port
(the first line says which).
"""

from __future__ import annotations

import argparse
import socket
import sys

from edge.output import OutputError
from edge.output.udp import PoseDecodeError, decode_pose, decode_pose_json, parse_address


def main() -> int:
    parser = argparse.ArgumentParser(description="print sipose poses received over UDP")
    parser.add_argument("--bind", default="127.0.0.1:9763", help="HOST:PORT to listen on")
    parser.add_argument("--count", type=int, default=0, help="stop after N frames (default: never)")
    parser.add_argument("--timeout", type=float, default=None, help="stop after S s without a datagram")
    args = parser.parse_args()

    try:
        host, port = parse_address(args.bind, bind=True)
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, port))
    except (OutputError, OSError) as exc:
        print(f"cannot listen on {args.bind}: {exc}", file=sys.stderr)
        return 2
    sock.settimeout(args.timeout)
    print(f"listening on {host}:{sock.getsockname()[1]}", flush=True)

    received = 0
    while args.count <= 0 or received < args.count:
        try:
            data, sender = sock.recvfrom(65535)
        except TimeoutError:
            print(f"no datagram for {args.timeout} s; {received} frames received", file=sys.stderr)
            return 1
        try:
            frame = decode_pose_json(data) if data[:1] == b"{" else decode_pose(data)
        except PoseDecodeError as exc:
            print(f"skipped a datagram from {sender[0]}:{sender[1]}: {exc}", file=sys.stderr, flush=True)
            continue
        received += 1
        x, y, z = frame.root_pos_m
        w, qx, qy, qz = frame.quat_local_wxyz()[0]
        print(
            f"seq={frame.seq} t_pose_s={frame.t_pose_s:.4f} latency_ms={frame.latency_ms:.1f} "
            f"root_pos_m=({x:.3f},{y:.3f},{z:.3f}) pelvis_wxyz=({w:.4f},{qx:.4f},{qy:.4f},{qz:.4f}) "
            f"contact=({frame.contact[0]:.2f},{frame.contact[1]:.2f}) conf={frame.confidence:.2f} "
            f"dropout={int(frame.camera_dropout)}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

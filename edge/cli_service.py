"""`sipose service --config FILE`: the appliance under systemd (edge.service.app; deploy/sipose.service)."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
from pathlib import Path


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = groups.add_parser("service", help="boot-and-capture: the appliance as systemd runs it")
    p.add_argument("--config", type=Path, required=True, help="service config (JSON; deploy/config.json)")
    p.set_defaults(func=cmd_service)


def cmd_service(args: argparse.Namespace) -> int:
    from edge.service.app import ServiceConfig, run_service
    from edge.service.notify import SystemdNotifier

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")  # the journal adds the time
    config = ServiceConfig.load(args.config)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    result = run_service(config, stop, SystemdNotifier())
    print(json.dumps(result, indent=2), flush=True)
    return 0

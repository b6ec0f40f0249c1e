"""Talking to one pod over any PodTransport: read INFO, run commands and wait for their results.

A command is a COMMAND feature report with a fresh token; the pod answers in its COMMAND_RESULT feature
report, which the client polls until the token matches and the status is no longer PENDING (calibrations
run for seconds). Samples keep flowing on the transport meanwhile; this class never reads them.
"""

from __future__ import annotations

import itertools
import time

from edge.pods.errors import CommandFailed, PodDisconnected, PodTimeout, ProtocolError
from edge.pods.protocol import (
    REPORT_RATES_HZ,
    BodyLocation,
    Command,
    CommandReport,
    CommandResultReport,
    CommandStatus,
    InfoReport,
    ReportId,
    Vec3,
    args_duration,
    args_reboot_bootloader,
    args_set_body_location,
    args_set_rate,
    args_time_sync,
)
from edge.pods.transport import PodTransport

COMMAND_TIMEOUT_S = 2.0
RESULT_POLL_INTERVAL_S = 0.01
# A calibration holds the pod still for its duration; allow that plus the usual command time.
CALIBRATION_MARGIN_S = 2.0


class PodClient:
    """Commands and INFO for one pod; `transport` stays owned by the caller."""

    def __init__(self, transport: PodTransport) -> None:
        self.transport = transport
        self.bad_result_count = 0  # COMMAND_RESULT reads that failed to decode (and were retried)
        # Token 0 is what a pod reports before any command (NO_COMMAND), so never use it.
        self._tokens = itertools.cycle(range(1, 256))

    def info(self) -> InfoReport:
        return InfoReport.decode(self.transport.get_feature(ReportId.INFO))

    def last_result(self) -> CommandResultReport:
        return CommandResultReport.decode(self.transport.get_feature(ReportId.COMMAND_RESULT))

    def command(
        self, cmd: Command, args: bytes = b"", timeout_s: float = COMMAND_TIMEOUT_S
    ) -> CommandResultReport:
        """Send `cmd` and wait for its result; CommandFailed on a non-OK status, PodTimeout without one."""
        cmd = Command(cmd)
        token = next(self._tokens)
        self.transport.set_feature(CommandReport(command=cmd, token=token, args=args).encode())
        deadline = time.monotonic() + timeout_s
        last_seen = "no answer"
        while True:
            try:
                result = self.last_result()
            except ProtocolError as err:
                # A corrupted answer on a noisy link: the pod still holds the result, so read it again.
                self.bad_result_count += 1
                last_seen = f"bad COMMAND_RESULT ({err})"
            except PodTimeout as err:
                last_seen = str(err)
            else:
                if result.token == token and result.status != CommandStatus.PENDING:
                    if result.status != CommandStatus.OK:
                        raise CommandFailed(
                            f"pod {self.transport.url!r}: {cmd.name} answered {result.status.name}"
                        )
                    return result
                last_seen = f"token {result.token} status {result.status.name}"
            if time.monotonic() >= deadline:
                raise PodTimeout(
                    f"pod {self.transport.url!r}: no result for {cmd.name} (token {token}) within "
                    f"{timeout_s} s; last seen: {last_seen}"
                )
            time.sleep(RESULT_POLL_INTERVAL_S)

    # --- one helper per command ------------------------------------------------------------------------

    def set_body_location(self, location: BodyLocation) -> None:
        self.command(Command.SET_BODY_LOCATION, args_set_body_location(location))

    def set_rate(self, report_rate_hz: int) -> None:
        if report_rate_hz not in REPORT_RATES_HZ:
            raise ValueError(f"report rate {report_rate_hz} Hz; the pod supports {REPORT_RATES_HZ}")
        self.command(Command.SET_RATE, args_set_rate(report_rate_hz))

    def identify(self, duration_ms: int = 3000) -> None:
        """Blink the pod's LED for `duration_ms` (0 stops it)."""
        self.command(Command.IDENTIFY, args_duration(duration_ms))

    def calibrate_gyro(self, duration_ms: int = 2000) -> Vec3:
        """Measure the gyro bias at rest; returns gyro_bias_rps (CommandFailed NOT_AT_REST if it moved)."""
        result = self.command(
            Command.CALIBRATE_GYRO, args_duration(duration_ms), duration_ms / 1000 + CALIBRATION_MARGIN_S
        )
        return result.payload_vec3()

    def calibrate_accel(self, duration_ms: int = 2000) -> Vec3:
        """Measure the accelerometer's per-axis gain while the pod rests; returns acc_scale."""
        result = self.command(
            Command.CALIBRATE_ACCEL, args_duration(duration_ms), duration_ms / 1000 + CALIBRATION_MARGIN_S
        )
        return result.payload_vec3()

    def save_calibration(self) -> None:
        """Write body location, rate and calibration to the pod's flash."""
        self.command(Command.SAVE_CALIBRATION)

    def time_sync(self, host_time_us: int | None = None) -> int:
        """Tell the pod the host time (default: time.monotonic in us); returns the pod time it arrived at."""
        if host_time_us is None:
            host_time_us = time.monotonic_ns() // 1000
        return self.command(Command.TIME_SYNC, args_time_sync(host_time_us)).payload_u64()

    def reset_counters(self) -> None:
        self.command(Command.RESET_COUNTERS)

    def reboot_to_bootloader(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Reset the pod into its ROM USB bootloader; the link goes away, which counts as success."""
        try:
            self.command(Command.REBOOT_BOOTLOADER, args_reboot_bootloader(), timeout_s)
        except PodDisconnected:
            # The pod may reset before its result can be read: the device vanishing is the expected outcome.
            return

"""100,000 random and mutated reports: the decoder raises nothing but ProtocolError, and counts every one."""

from __future__ import annotations

import math
import random
import struct

from podkit import reseal

from edge.pods.protocol import (
    REASONS,
    BodyLocation,
    CalibFlags,
    CommandResultReport,
    CommandStatus,
    Hardware,
    InfoReport,
    LedCode,
    ReportCounters,
    SampleFlags,
    SampleReport,
    decode_report,
)

FUZZ_COUNT = 100_000
SEED = 20240601

_NASTY_F32 = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e-45, 3.4028234663852886e38)


def _valid_reports(rng: random.Random) -> list[bytes]:
    """A pool of well-formed reports of every pod -> host kind to mutate."""
    pool = []
    for _ in range(64):
        axis = [rng.gauss(0, 1) for _ in range(4)]
        norm = math.sqrt(sum(a * a for a in axis))
        pool.append(
            SampleReport(
                seq=rng.randrange(2**32),
                t_pod_us=rng.randrange(2**64),
                flags=SampleFlags(rng.randrange(2**9)),
                quat_world_from_sensor=(axis[0] / norm, axis[1] / norm, axis[2] / norm, axis[3] / norm),
                acc_world_mps2=(rng.uniform(-300, 300), rng.uniform(-300, 300), rng.uniform(-300, 300)),
                gyr_sensor_rps=(rng.uniform(-70, 70), rng.uniform(-70, 70), rng.uniform(-70, 70)),
                temperature_c=rng.randrange(-4000, 12000) / 100,
                dropped_count=rng.randrange(2**16),
                body_location=rng.choice(list(BodyLocation)),
            ).encode()
        )
        pool.append(
            InfoReport(
                fw_version=(rng.randrange(256), rng.randrange(256), rng.randrange(256)),
                hardware=rng.choice(list(Hardware)),
                serial=rng.randbytes(8).hex().upper(),
                body_location=rng.choice(list(BodyLocation)),
                imu_who_am_i=rng.randrange(256),
                report_rate_hz=rng.choice((25, 50, 100, 200)),
                fusion_rate_hz=400,
                measured_imu_rate_mhz=rng.randrange(2**32),
                uptime_ms=rng.randrange(2**32),
                usb_dropped_count=rng.randrange(2**32),
                i2c_error_count=rng.randrange(2**32),
                imu_reinit_count=rng.randrange(2**16),
                fifo_overflow_count=rng.randrange(2**16),
                calib_flags=CalibFlags(rng.randrange(16)),
                status=rng.choice(list(LedCode)),
                gyro_bias_rps=(rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)),
                temperature_c=rng.randrange(-4000, 12000) / 100,
            ).encode()
        )
        pool.append(
            CommandResultReport(
                command=rng.randrange(256),
                token=rng.randrange(256),
                status=rng.choice(list(CommandStatus)),
                t_pod_us=rng.randrange(2**64),
                payload=rng.randbytes(50),
            ).encode()
        )
    return pool


def _mutate(rng: random.Random, pool: list[bytes]) -> bytes:
    base = bytearray(rng.choice(pool))
    kind = rng.randrange(10)
    if kind == 0:  # untouched: must decode
        return bytes(base)
    if kind == 1:  # 1..8 bit flips
        for _ in range(rng.randint(1, 8)):
            base[rng.randrange(64)] ^= 1 << rng.randrange(8)
        return bytes(base)
    if kind == 2:  # truncation, down to nothing
        return bytes(base[: rng.randrange(64)])
    if kind == 3:  # extension
        return bytes(base) + rng.randbytes(rng.randint(1, 64))
    if kind == 4:  # random bytes of random length
        return rng.randbytes(rng.choice((64, 64, rng.randrange(0, 200))))
    if kind == 5:  # garbage with a valid CRC and a plausible id: exercises every field check
        garbage = bytes([rng.randrange(0, 6)]) + rng.randbytes(61)
        return reseal(garbage + b"\0\0")
    if kind == 6:  # one byte set to a random value, re-sealed: bad enums, versions, ids
        base[rng.randrange(62)] = rng.randrange(256)
        return reseal(bytes(base))
    if kind == 7:  # one f32 slot replaced by a nasty value, re-sealed
        offset = rng.randrange(16, 60, 4)
        struct.pack_into("<f", base, offset, rng.choice(_NASTY_F32))
        return reseal(bytes(base))
    if kind == 8:  # bit flips, re-sealed so the CRC no longer protects the fields
        for _ in range(rng.randint(1, 4)):
            base[rng.randrange(62)] ^= 1 << rng.randrange(8)
        return reseal(bytes(base))
    # a good report with a wrong CRC byte only
    base[62 + rng.randrange(2)] ^= 1 + rng.randrange(255)
    return bytes(base)


def test_fuzzed_reports_raise_only_protocol_error_and_all_are_counted() -> None:
    rng = random.Random(SEED)
    pool = _valid_reports(rng)
    counters = ReportCounters()
    for _ in range(FUZZ_COUNT):
        data = _mutate(rng, pool)
        # ReportCounters catches ProtocolError only: anything else escapes and fails this test.
        report = counters.decode(data)
        if report is not None:
            # An accepted report is self-consistent: it re-encodes to bytes that decode to itself.
            assert decode_report(report.encode()) == report
    assert counters.good_count + counters.bad_count == FUZZ_COUNT
    assert set(counters.bad_counts) <= set(REASONS)
    # Every reason was reached, so the mutations exercise the whole decoder.
    assert set(counters.bad_counts) == set(REASONS), dict(counters.bad_counts)
    assert counters.good_count > FUZZ_COUNT // 20

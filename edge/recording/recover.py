"""Salvage an MCAP file whose writer never finished (killed, power cut, disk full) into a valid one.

mcap 1.6's `make_reader` refuses such a file (no summary, a torn last record); `StreamReader` yields
every complete record, chunks included, until it meets the tear and raises `EndOfFile`. So: stream the
source, copy schemas, channels and messages into a fresh `Writer`, stop at the first record that does
not read, and say how the source ended.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from edge.recording import RecordingError

_RECORD_SIZE_LIMIT = 256 * 2**20  # a torn length field must not make us allocate gigabytes


@dataclass
class RecoverResult:
    source: Path
    out: Path
    messages_kept: int = 0
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    orphan_messages: int = 0  # messages whose channel never appeared (skipped)
    start_ns: int | None = None  # earliest kept log_time
    end_ns: int | None = None  # latest kept log_time
    ended_cleanly: bool = False  # the source had its footer and closing magic
    stop_reason: str = ""  # why reading stopped early ("" when it ended cleanly)

    @property
    def span_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9


def default_output_path(source: Path) -> Path:
    """`x.mcap` -> `x.recovered.mcap` (anything else gets `.recovered.mcap` appended)."""
    if source.suffix == ".mcap":
        return source.with_suffix(".recovered.mcap")
    return source.with_name(source.name + ".recovered.mcap")


def recover_mcap(source: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> RecoverResult:
    """Copy every complete message of `source` (with its schema and channel) into a new valid MCAP."""
    source = Path(source)
    out = Path(out) if out is not None else default_output_path(source)
    if not source.is_file():
        raise RecordingError(f"{source}: no such file")
    if out.resolve() == source.resolve():
        raise RecordingError(f"{out}: the output must not be the file being recovered")
    with source.open("rb") as f:
        magic = f.read(8)
    if magic != b"\x89MCAP0\r\n":
        raise RecordingError(f"{source}: not an MCAP file (it starts with {magic[:8]!r}, not the MCAP magic)")

    result = RecoverResult(source, out)
    tmp = out.with_name(out.name + ".part")
    with source.open("rb") as src, tmp.open("wb") as dst:
        writer = Writer(dst)
        writer.start(profile="sipose", library="sipose recover")
        _copy(StreamReader(src, validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT), writer, result)
        writer.finish()
    os.replace(tmp, out)
    return result


def _copy(reader: StreamReader, writer: Writer, result: RecoverResult) -> None:
    schema_ids: dict[int, int] = {0: 0}  # source id -> output id (0: no schema)
    channel_ids: dict[int, int] = {}
    channel_topics: dict[int, str] = {}
    records = reader.records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except (EndOfFile, struct.error):  # struct.error: a fixed-size field cut short
            result.stop_reason = "the file ends inside a record (the writer did not finish)"
            return
        except InvalidMagic:
            result.stop_reason = "the closing magic is missing or damaged"
            return
        except (McapError, ValueError, KeyError, IndexError) as exc:  # CRC, torn fields
            result.stop_reason = f"a damaged record: {exc}"
            return
        if isinstance(record, Schema) and record.id not in schema_ids:
            schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in channel_ids:
            channel_ids[record.id] = writer.register_channel(
                record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), record.metadata
            )
            channel_topics[record.id] = record.topic
        elif isinstance(record, Message):
            _copy_message(record, writer, channel_ids, channel_topics, result)
        elif isinstance(record, Footer):
            result.ended_cleanly = True


def _copy_message(
    message: Message,
    writer: Writer,
    channel_ids: dict[int, int],
    channel_topics: dict[int, str],
    result: RecoverResult,
) -> None:
    out_id = channel_ids.get(message.channel_id)
    if out_id is None:
        result.orphan_messages += 1
        return
    writer.add_message(out_id, message.log_time, message.data, message.publish_time, message.sequence)
    result.messages_kept += 1
    topic = channel_topics[message.channel_id]
    result.messages_by_topic[topic] = result.messages_by_topic.get(topic, 0) + 1
    result.start_ns = message.log_time if result.start_ns is None else min(result.start_ns, message.log_time)
    result.end_ns = message.log_time if result.end_ns is None else max(result.end_ns, message.log_time)

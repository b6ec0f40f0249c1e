"""Salvage an MCAP file whose writer never finished (killed, power cut, disk full) into a valid one.

Walks the source with edge.recording.reader.stream_records (every complete record, chunks included, up to
the tear), copies schemas, channels and messages into a fresh `Writer`, and says how the source ended.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Schema
from mcap.writer import Writer

from edge.recording import RecordingError
from edge.recording.reader import StreamEnd, open_checked, stream_records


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
    open_checked(source)
    if out.resolve() == source.resolve():
        raise RecordingError(f"{out}: the output must not be the file being recovered")

    result = RecoverResult(source, out)
    end = StreamEnd()
    tmp = out.with_name(out.name + ".part")
    with source.open("rb") as src, tmp.open("wb") as dst:
        writer = Writer(dst)
        writer.start(profile="sipose", library="sipose recover")
        _copy(stream_records(src, end), writer, result)
        writer.finish()
    result.ended_cleanly, result.stop_reason = end.ended_cleanly, end.stop_reason
    os.replace(tmp, out)
    return result


def _copy(records, writer: Writer, result: RecoverResult) -> None:
    schema_ids: dict[int, int] = {0: 0}  # source id -> output id (0: no schema)
    channel_ids: dict[int, int] = {}
    channel_topics: dict[int, str] = {}
    for record in records:
        if isinstance(record, Schema) and record.id not in schema_ids:
            schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in channel_ids:
            channel_ids[record.id] = writer.register_channel(
                record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), record.metadata
            )
            channel_topics[record.id] = record.topic
        elif isinstance(record, Message):
            _copy_message(record, writer, channel_ids, channel_topics, result)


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

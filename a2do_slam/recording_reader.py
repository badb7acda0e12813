"""Reading a run's MCAP back: every completed chunk, also from a file cut off by a crash.

`read_messages` yields (topic, schema name, log time, decoded message): protobuf messages through
the Foxglove schemas stored in the file, JSON channels as dicts. `summarize_recording` is what
`a2do-slam info run.mcap` prints.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from a2do_slam.errors import DataError


def _records(path: Path, state: dict) -> Iterator:
    """Records in file order; a file cut short ends at its last complete chunk."""
    state["complete"] = False
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Footer):
                    state["complete"] = True
                yield record
        except EndOfFile:
            state["truncated"] = True
        except McapError as err:
            if not state.get("any"):
                raise DataError(path, f"not a readable MCAP file ({err})") from None
            state["truncated"] = True


def read_messages(path: Path | str, topics: set[str] | None = None, decode: bool = True, state: dict | None = None) -> Iterator[tuple[str, str, int, object]]:
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "no such file")
    state = {} if state is None else state
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders = {}
    factory = DecoderFactory()
    for record in _records(path, state):
        state["any"] = True
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Metadata):
            state.setdefault("metadata", {})[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            channel = channels[record.channel_id]
            if topics is not None and channel.topic not in topics:
                continue
            schema = schemas.get(channel.schema_id)
            name = schema.name if schema is not None else ""
            if not decode:
                yield channel.topic, name, record.log_time, record.data
            elif channel.message_encoding == "json":
                yield channel.topic, name, record.log_time, json.loads(record.data)
            else:
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                yield channel.topic, name, record.log_time, decoders[channel.id](record.data)


def summarize_recording(path: Path | str) -> dict:
    """Topics with schema, message count and first/last stamp; metadata; whether the file is whole."""
    state: dict = {}
    topics: dict[str, dict] = {}
    for topic, schema, stamp, _ in read_messages(path, decode=False, state=state):
        t = topics.setdefault(topic, {"schema": schema, "messages": 0, "first_ns": stamp, "last_ns": stamp})
        t["messages"] += 1
        t["first_ns"], t["last_ns"] = min(t["first_ns"], stamp), max(t["last_ns"], stamp)
    first = min((t["first_ns"] for t in topics.values()), default=0)
    last = max((t["last_ns"] for t in topics.values()), default=0)
    return {
        "path": str(path),
        "complete": state.get("complete", False),
        "messages": sum(t["messages"] for t in topics.values()),
        "duration_s": (last - first) / 1e9,
        "topics": dict(sorted(topics.items())),
        "metadata": {k: v for k, v in state.get("metadata", {}).items() if k != "config"},
    }


def format_recording_summary(s: dict) -> str:
    status = "complete" if s["complete"] else "cut short (completed chunks read)"
    lines = [f"{s['path']}: MCAP recording, {s['messages']} messages over {s['duration_s']:.2f} s, {status}"]
    for name, data in s["metadata"].items():
        lines.append(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()))
    width = max((len(t) for t in s["topics"]), default=0)
    for topic, t in s["topics"].items():
        lines.append(f"  {topic:{width}s}  {t['messages']:6d}  {t['schema']}")
    return "\n".join(lines)

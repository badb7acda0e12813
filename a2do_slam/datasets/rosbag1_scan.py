"""A sequential reader for ROS 1 bags whose index is missing or damaged (a recording cut off
before it was closed): it walks the records from the start, through chunks, and stops at the
first incomplete one. Format: ROS bag 2.0 (op codes 0x02 message, 0x05 chunk, 0x07 connection)."""

from __future__ import annotations

import bz2
import struct
from pathlib import Path

OP_MESSAGE, OP_CHUNK, OP_CONNECTION = 0x02, 0x05, 0x07
MAGIC = b"#ROSBAG V2.0\n"


def _fields(header: bytes) -> dict[str, bytes]:
    out, i = {}, 0
    while i + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, i)
        i += 4
        key, _, value = header[i : i + n].partition(b"=")
        out[key.decode()] = value
        i += n
    return out


def _records(buf: bytes, start: int = 0):
    """(header fields, data) records from a byte buffer; stops at a cut."""
    i = start
    while i + 4 <= len(buf):
        (hlen,) = struct.unpack_from("<I", buf, i)
        if i + 4 + hlen + 4 > len(buf):
            return
        header = buf[i + 4 : i + 4 + hlen]
        (dlen,) = struct.unpack_from("<I", buf, i + 4 + hlen)
        data_start = i + 8 + hlen
        if data_start + dlen > len(buf):
            return
        yield _fields(header), buf[data_start : data_start + dlen]
        i = data_start + dlen


def scan_ros1_bag(path: Path):
    """Yield (topic, msgtype, msgdef, time_ns, raw) for every complete message in file order."""
    buf = Path(path).read_bytes()
    if not buf.startswith(MAGIC):
        raise ValueError("not a ROS bag 2.0 file")
    connections: dict[int, tuple[str, str, str]] = {}

    def handle(fields, data):
        op = fields.get("op", b"\x00")[0]
        if op == OP_CONNECTION:
            conn = struct.unpack("<I", fields["conn"])[0]
            info = _fields(data)
            connections[conn] = (fields["topic"].decode(), info["type"].decode(), info.get("message_definition", b"").decode())
        elif op == OP_MESSAGE:
            conn = struct.unpack("<I", fields["conn"])[0]
            sec, nsec = struct.unpack("<II", fields["time"])
            if conn in connections:
                topic, msgtype, msgdef = connections[conn]
                yield topic, msgtype, msgdef, sec * 1_000_000_000 + nsec, data

    for fields, data in _records(buf, len(MAGIC)):
        op = fields.get("op", b"\x00")[0]
        if op == OP_CHUNK:
            compression = fields.get("compression", b"none").decode()
            if compression == "bz2":
                data = bz2.decompress(data)
            elif compression == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(data)
            for inner_fields, inner_data in _records(data):
                yield from handle(inner_fields, inner_data)
        else:
            yield from handle(fields, data)

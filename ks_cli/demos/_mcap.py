"""A fast path for the common MCAP case: uncompressed chunks, one JointState channel.

rosbags parses MCAP records one by one in Python (a few microseconds per message). Teleoperation
bags hold long runs of same-sized JointState records, so this scanner walks the file's records and,
at each message of a wanted channel, checks with numpy how many of the following records have the
same size and channel, taking the whole run at once as a 2-D byte array. Anything unexpected
(compressed chunks, other encodings, malformed records) returns None and the caller falls back on
rosbags, which then also produces the error message.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG_HEAD = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time


class _Bad(Exception):
    pass


def _string(buf: memoryview, at: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, at)
    end = at + 4 + n
    if end > len(buf):
        raise _Bad
    return bytes(buf[at + 4:end]).decode("utf-8", "replace"), end


def norm_topic(topic: str) -> str:
    """Topic name with exactly one leading slash."""
    return "/" + topic.strip().lstrip("/")


class _Channel:
    __slots__ = ("topic", "schema", "encoding", "times", "blocks", "singles")

    def __init__(self, topic: str, schema: str, encoding: str) -> None:
        self.topic, self.schema, self.encoding = norm_topic(topic), schema, encoding
        self.times: list[np.ndarray] = []
        self.blocks: list[np.ndarray] = []  # 2-D uint8 arrays of same-sized payloads
        self.singles: list[tuple[int, bytes]] = []


def _walk(buf: memoryview, start: int, end: int, schemas: dict[int, str], channels: dict[int, _Channel],
          wanted: set[str]) -> bool:
    """Walk records in buf[start:end]; True when a footer / data-end record closed the section."""
    arr = np.frombuffer(buf, dtype=np.uint8)
    at = start
    while at < end:
        if at + 9 > end:
            raise _Bad
        op = buf[at]
        (n,) = _U64.unpack_from(buf, at + 1)
        body = at + 9
        nxt = body + n
        if nxt > end:
            raise _Bad
        if op == 0x05:  # message
            (cid,) = _U16.unpack_from(buf, body)
            ch = channels.get(cid)
            if ch is not None and ch.topic in wanted:
                stride = 9 + n
                count = (end - at) // stride
                run = 1
                if count > 1:
                    view = arr[at:at + count * stride].reshape(count, stride)
                    same = (view[:, 0] == 0x05) & (view[:, 1:9] == arr[at + 1:at + 9]).all(axis=1) & \
                        (view[:, 9:11] == arr[body:body + 2]).all(axis=1)
                    run = int(np.argmin(same)) if not same.all() else count
                    run = max(run, 1)
                if run > 1:
                    view = arr[at:at + run * stride].reshape(run, stride)
                    times = np.ascontiguousarray(view[:, 9 + 6:9 + 14]).view("<u8").reshape(-1).astype(np.int64)
                    ch.times.append(times)
                    ch.blocks.append(view[:, 9 + _MSG_HEAD:])
                    at += run * stride
                    continue
                (log_time,) = _U64.unpack_from(buf, body + 6)
                ch.singles.append((int(log_time), bytes(buf[body + _MSG_HEAD:nxt])))
        elif op == 0x06:  # chunk
            c = body + 24 + 4
            compression, c = _string(buf, c)
            (size,) = _U64.unpack_from(buf, c)
            if compression:
                raise _Bad
            _walk(buf, c + 8, c + 8 + size, schemas, channels, wanted)
        elif op == 0x03:  # schema
            (sid,) = _U16.unpack_from(buf, body)
            name, _ = _string(buf, body + 2)
            schemas[sid] = name
        elif op == 0x04:  # channel
            cid, sid = struct.unpack_from("<HH", buf, body)
            topic, c = _string(buf, body + 4)
            encoding, _ = _string(buf, c)
            if cid not in channels:
                channels[cid] = _Channel(topic, schemas.get(sid, ""), encoding)
        elif op in (0x0F, 0x02):  # data end, footer
            return True
        at = nxt
    return False


def scan_mcap(files: list[Path], topics: list[str]) -> dict[str, tuple[str, np.ndarray, list]] | None:
    """Messages of `topics` (compared with one leading slash) from complete, uncompressed MCAP files.

    Returns
    -------
    dict topic -> (schema name, log times (ns, int64, sorted), payloads in the same order: a 2-D
    uint8 array when every payload has the same size, else a list of bytes), or None when the files
    are not in the simple form this scanner handles.
    """
    wanted = {norm_topic(t) for t in topics}
    channels_all: list[_Channel] = []
    for f in files:
        try:
            data = f.read_bytes()
        except OSError:
            return None
        if len(data) < 16 or not data.startswith(MAGIC) or not data.endswith(MAGIC):
            return None
        schemas: dict[int, str] = {}
        channels: dict[int, _Channel] = {}
        try:
            if not _walk(memoryview(data), 8, len(data) - 8, schemas, channels, wanted):
                return None
        except (_Bad, struct.error, ValueError, IndexError):
            return None
        channels_all.extend(channels.values())
    out: dict[str, tuple[str, np.ndarray, list]] = {}
    for topic in wanted:
        chans = [c for c in channels_all if c.topic == topic]
        if not chans:
            continue
        if len({c.schema for c in chans}) != 1 or any(c.encoding != "cdr" for c in chans):
            return None
        times = [t for c in chans for t in c.times] + [np.array([t for c in chans for t, _ in c.singles],
                                                                 dtype=np.int64)]
        t_all = np.concatenate(times)
        in_order = bool(np.all(np.diff(t_all) >= 0))
        order = slice(None) if in_order else np.argsort(t_all, kind="stable")
        sizes = {b.shape[1] for c in chans for b in c.blocks} | {len(p) for c in chans for _, p in c.singles}
        if len(sizes) == 1:
            size = sizes.pop()
            parts = [b for c in chans for b in c.blocks]
            singles = [np.frombuffer(p, dtype=np.uint8) for c in chans for _, p in c.singles]
            if singles:
                parts.append(np.vstack(singles).reshape(-1, size))
            if len(parts) == 1:
                payload = parts[0][order]
            else:
                payload = np.concatenate(parts, axis=0)[order] if parts else np.zeros((0, size), np.uint8)
        else:
            rows = [bytes(r) for c in chans for b in c.blocks for r in b] + [p for c in chans for _, p in c.singles]
            payload = rows if in_order else [rows[i] for i in order]
        out[topic] = (chans[0].schema, t_all[order], payload)
    return out


__all__ = ["scan_mcap", "norm_topic"]

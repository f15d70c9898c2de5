"""Vectorised decoding of JointState runs: the fast paths of `ks_cli.demos.rosbag.read_bag`.

Teleoperation rigs publish the same joint names in every message, so every serialised JointState
has the same length and the same bytes between the stamp and the positions; the stamps and
positions then sit at fixed offsets and are read for all messages at once with numpy
(`decode_block`). Two callers: messages already read by rosbags (`fast_joint_states`) and
uncompressed MCAP bags scanned without rosbags' per-record loop (`read_mcap_fast`, on
`ks_cli.demos._mcap`). Each returns None when the bag is not in that simple form; the caller then
decodes message by message with rosbags, which also words the errors.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.demos._mcap import norm_topic

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"


def decode_block(decoder: Any, rec: np.ndarray, buf: np.ndarray, cdr: bool) -> tuple[np.ndarray, ...] | None:
    """Vectorised decoding of plain JointState messages that share one byte layout.

    Teleoperation rigs publish the same joint names in every message, so every serialised message
    has the same length and the same bytes between the stamp and the positions. Then the stamps and
    positions sit at fixed offsets and are read for all messages at once with numpy. Returns None
    (the caller decodes message by message) when the layout differs anywhere.

    Parameters
    ----------
    decoder : has ``deserialize(raw, msgtype)`` (an ``AnyReader``).
    rec : ndarray, shape (M,), record times in ns.
    buf : ndarray of uint8, shape (M, L), the serialised messages.
    cdr : ROS 2 (CDR) rather than ROS 1 serialisation.
    """
    if buf.ndim != 2 or buf.shape[0] == 0 or buf.shape[1] < 16:
        return None
    raw0 = buf[0].tobytes()
    try:
        msg0 = decoder.deserialize(raw0, JOINT_STATE)
    except Exception:
        return None
    names = [str(n) for n in msg0.name]
    pos0 = np.asarray(msg0.position, dtype="<f8")
    n_j = len(names)
    if n_j == 0 or pos0.size != n_j:
        return None
    if cdr and raw0[:2] != b"\x00\x01":  # only little-endian CDR
        return None
    sec_t = "<i4" if cdr else "<u4"
    sec0 = int(np.frombuffer(raw0, sec_t, 1, 4)[0])
    nsec0 = int(np.frombuffer(raw0, "<u4", 1, 8)[0])
    if (sec0, nsec0) != (int(msg0.header.stamp.sec), int(msg0.header.stamp.nanosec)):
        return None
    at = raw0.find(pos0.tobytes(), 12)
    if at < 12:
        return None
    if not np.array_equal(buf[:, 12:at], np.broadcast_to(buf[0, 12:at], (buf.shape[0], at - 12))):
        return None
    pos = np.ascontiguousarray(buf[:, at:at + 8 * n_j]).view("<f8").astype(np.float64)
    sec = np.ascontiguousarray(buf[:, 4:8]).view(sec_t).reshape(-1).astype(np.int64)
    nsec = np.ascontiguousarray(buf[:, 8:12]).view("<u4").reshape(-1).astype(np.int64)
    return sec * 1_000_000_000 + nsec, np.asarray(rec, dtype=np.int64), pos, names


def fast_joint_states(reader: Any, msgs: list[tuple[Any, int, Any]]) -> tuple[np.ndarray, ...] | None:
    """`decode_block` on messages read by rosbags (one connection, equal sizes)."""
    if msgs[0][0].msgtype != JOINT_STATE or len({id(c) for c, _, _ in msgs}) != 1:
        return None
    size = len(msgs[0][2])
    if any(len(r) != size for _, _, r in msgs):
        return None
    buf = np.frombuffer(b"".join(bytes(r) for _, _, r in msgs), dtype=np.uint8).reshape(len(msgs), size)
    rec = np.fromiter((int(ts) for _, ts, _ in msgs), dtype=np.int64, count=len(msgs))
    return decode_block(reader, rec, buf, bool(getattr(reader, "is2", False)))


@functools.lru_cache(maxsize=2)
def typestore(ros2: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)


class _CdrDecoder:
    """``deserialize(raw, msgtype)`` with the standard ROS 2 types (JointState, String)."""

    @staticmethod
    def deserialize(raw: bytes, msgtype: str) -> Any:
        return typestore(True).deserialize_cdr(raw, msgtype)


def read_mcap_fast(path: Path, topic: str, phase_topic: str | None, demo_topic: str | None) -> tuple | None:
    """Joint states and String topics of an uncompressed MCAP bag, without rosbags' per-record loop.

    Returns None whenever the bag is not in that simple form or anything looks wrong; the caller
    then reads it with rosbags, which also words the errors.
    """
    from ks_cli.demos._mcap import scan_mcap

    if path.is_dir():
        if not (path / "metadata.yaml").is_file() or any(path.glob("*.db3")):
            return None
        files = sorted(path.glob("*.mcap"))
    else:
        files = [path] if path.suffix.lower() == ".mcap" else []
    if not files:
        return None
    found = scan_mcap(files, [topic, phase_topic or "/phase", demo_topic or "/demo"])
    if found is None or norm_topic(topic) not in found:
        return None
    schema, times, payload = found[norm_topic(topic)]
    if schema != JOINT_STATE or not isinstance(payload, np.ndarray) or payload.shape[0] == 0:
        return None
    decoded = decode_block(_CdrDecoder, times, payload, True)
    if decoded is None:
        return None
    events: list[list[tuple[int, str]]] = []
    for given, default in ((phase_topic, "/phase"), (demo_topic, "/demo")):
        entry = found.get(norm_topic(given or default))
        if entry is None:
            if given is not None:
                return None  # the slow path reports the missing topic
            events.append([])
            continue
        schema_s, times_s, pl = entry
        if schema_s != STRING:
            return None
        try:
            events.append([(int(ts), str(_CdrDecoder.deserialize(bytes(r), STRING).data)) for ts, r in zip(times_s, pl)])
        except Exception:
            return None
    return decoded, events[0], events[1]


__all__ = ["JOINT_STATE", "STRING", "decode_block", "fast_joint_states", "read_mcap_fast", "typestore"]

"""ROS 1 bags and ROS 2 bags (sqlite3 and MCAP storage) through ``rosbags`` (no ROS install).

Joint angles come from ``sensor_msgs/msg/JointState`` messages on a topic (default
``/joint_states``), or from a JointState nested one level inside another message (for example
``robot_calibration_msgs/CaptureConfig``). Time stamps are the message headers' stamps; when every
header stamp is zero (captures that never set them) the bag's record times are used instead.

Two optional ``std_msgs/msg/String`` topics:

* the phase topic (default ``/phase``): each message names the phase that starts at its record
  time (``approach``, ``grasp``, ``manipulate``, ``release``; ``""``/``none`` ends the current one);
* the demo topic (default ``/demo``): each message starts a new demonstration, its data a JSON
  object ``{"name", "object", "object_size": [x, y, z] (m), "object_shape"}``. Without it the bag
  is one demonstration named after the bag, object metadata from a sidecar ``<bag>.json``.

String topics carry no header, so their record times are moved onto the header clock by the median
offset between the JointState header stamps and their record times.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.demos.csv import check_time, object_meta, read_sidecar
from ks_cli.demos.model import PHASE_NAMES, Demonstration
from ks_cli.errors import KsError

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"


def _norm(topic: str) -> str:
    from ks_cli.demos._mcap import norm_topic

    return norm_topic(topic)


def _open(path: Path):
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([path])
        reader.open()
    except Exception as exc:  # rosbags raises several error types for empty / truncated / foreign files
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        msg = msg.replace("('", "").replace("',)", "")
        raise KsError(f"not a readable ROS bag (empty, truncated or damaged: {msg})", path) from None
    return reader


def _nested_joint_state(msg: Any) -> tuple[str, Any] | None:
    for key, value in vars(msg).items():
        if getattr(value, "__msgtype__", None) == JOINT_STATE:
            return key, value
    return None


def _topics(reader: Any) -> str:
    return ", ".join(f"{c.topic} ({c.msgtype})" for c in sorted(reader.connections, key=lambda c: c.topic)) or "none"


def _strings(reader: Any, topic: str | None, required: bool, path: Path) -> list[tuple[int, str]]:
    if topic is None:
        return []
    conns = [c for c in reader.connections if _norm(c.topic) == _norm(topic)]
    if not conns:
        if required:
            raise KsError(f"no topic '{topic}'; the bag has: {_topics(reader)}", path)
        return []
    bad = [c for c in conns if c.msgtype != STRING]
    if bad:
        raise KsError(f"topic '{topic}' carries {bad[0].msgtype}, expected {STRING}", path)
    out = []
    for conn, ts, raw in reader.messages(connections=conns):
        out.append((int(ts), str(reader.deserialize(raw, conn.msgtype).data)))
    return out


def _decode_block(decoder: Any, rec: np.ndarray, buf: np.ndarray, cdr: bool) -> tuple[np.ndarray, ...] | None:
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


def _fast_joint_states(reader: Any, msgs: list[tuple[Any, int, Any]]) -> tuple[np.ndarray, ...] | None:
    """`_decode_block` on messages read by rosbags (one connection, equal sizes)."""
    if msgs[0][0].msgtype != JOINT_STATE or len({id(c) for c, _, _ in msgs}) != 1:
        return None
    size = len(msgs[0][2])
    if any(len(r) != size for _, _, r in msgs):
        return None
    buf = np.frombuffer(b"".join(bytes(r) for _, _, r in msgs), dtype=np.uint8).reshape(len(msgs), size)
    rec = np.fromiter((int(ts) for _, ts, _ in msgs), dtype=np.int64, count=len(msgs))
    return _decode_block(reader, rec, buf, bool(getattr(reader, "is2", False)))


@functools.lru_cache(maxsize=2)
def _store(ros2: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)


class _CdrDecoder:
    """``deserialize(raw, msgtype)`` with the standard ROS 2 types (JointState, String)."""

    @staticmethod
    def deserialize(raw: bytes, msgtype: str) -> Any:
        return _store(True).deserialize_cdr(raw, msgtype)


def _read_mcap_fast(path: Path, topic: str, phase_topic: str | None, demo_topic: str | None) -> tuple | None:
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
    if found is None or _norm(topic) not in found:
        return None
    schema, times, payload = found[_norm(topic)]
    if schema != JOINT_STATE or not isinstance(payload, np.ndarray) or payload.shape[0] == 0:
        return None
    decoded = _decode_block(_CdrDecoder, times, payload, True)
    if decoded is None:
        return None
    events: list[list[tuple[int, str]]] = []
    for given, default in ((phase_topic, "/phase"), (demo_topic, "/demo")):
        entry = found.get(_norm(given or default))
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


def _joint_states(reader: Any, topic: str, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """(header stamps ns, record times ns, positions (M, J), joint names) of a topic (int64 stamps)."""
    conns = [c for c in reader.connections if _norm(c.topic) == _norm(topic)]
    if not conns:
        raise KsError(f"no topic '{topic}'; the bag has: {_topics(reader)} (choose one with --topic)", path)
    try:
        msgs = list(reader.messages(connections=conns))
    except Exception as exc:
        raise KsError(f"bag is truncated or damaged while reading '{topic}' ({type(exc).__name__}: {exc})",
                      path) from None
    if not msgs:
        raise KsError(f"topic '{topic}' has no messages (empty or truncated bag)", path)
    fast = _fast_joint_states(reader, msgs)
    if fast is not None:
        return fast
    stamps: list[int] = []
    rec: list[int] = []
    rows: list[np.ndarray] = []
    names: list[str] | None = None
    for k, (conn, ts, raw) in enumerate(msgs):
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise KsError(f"message {k + 1} on '{topic}' cannot be decoded ({type(exc).__name__}: {exc})", path) \
                from None
        if conn.msgtype != JOINT_STATE:
            found = _nested_joint_state(msg)
            if found is None:
                raise KsError(f"topic '{topic}' carries {conn.msgtype}, which holds no {JOINT_STATE}", path)
            msg = found[1]
        pos = np.asarray(msg.position, dtype=float)
        these = [str(n) for n in msg.name]
        if names is None:
            names = these
            if not names:
                raise KsError(f"JointState messages on '{topic}' carry no joint names", path)
        if len(pos) != len(these):
            raise KsError(f"message {k + 1} on '{topic}' has {len(these)} names but {len(pos)} positions", path)
        if these != names:
            index = {n: i for i, n in enumerate(these)}
            missing = [n for n in names if n not in index]
            if missing:
                raise KsError(f"message {k + 1} on '{topic}' lacks the joint(s) {', '.join(missing)}", path)
            pos = pos[[index[n] for n in names]]
        stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
        rec.append(int(ts))
        rows.append(pos)
    assert names is not None
    return np.asarray(stamps, dtype=np.int64), np.asarray(rec, dtype=np.int64), np.vstack(rows), names


def _phases(events: list[tuple[float, str]], t0: float, t1: float, path: Path) -> dict[str, tuple[float, float]]:
    phases: dict[str, tuple[float, float]] = {}
    current: tuple[str, float] | None = None
    for when, label in events + [(t1, "")]:
        label = label.strip().lower()
        if when > t1 and label:
            continue  # a phase that starts after the last joint state
        when = min(max(when, t0), t1)
        if current is not None:
            phases[current[0]] = (current[1] - t0, when - t0)
            current = None
        if label in ("", "none", "end"):
            continue
        if label not in PHASE_NAMES:
            raise KsError(f"unknown phase {label!r} on the phase topic (expected one of {', '.join(PHASE_NAMES)})", path)
        if label in phases:
            raise KsError(f"phase {label!r} occurs twice in one demonstration; phases must be contiguous", path)
        current = (label, when)
    return phases


def read_bag(
    path: Path,
    *,
    topic: str = "/joint_states",
    phase_topic: str | None = None,
    demo_topic: str | None = None,
    notes: list[str] | None = None,
) -> list[Demonstration]:
    """Read the demonstrations of a bag (raw joint names and units; each t starts at 0).

    Parameters
    ----------
    path : a ROS 1 ``.bag`` file or a ROS 2 bag folder (``metadata.yaml`` + ``.db3``/``.mcap``).
    topic : the JointState topic.
    phase_topic : String topic with phase names; ``None`` reads ``/phase`` when the bag has it.
    demo_topic : String topic delimiting demonstrations; ``None`` reads ``/demo`` when the bag has it.
    notes : when given, receives remarks on what the reader had to decide (e.g. record times used).
    """
    fast = _read_mcap_fast(path, topic, phase_topic, demo_topic)
    if fast is not None:
        (stamps, rec, q, names), phase_ev, demo_ev = fast
    else:
        reader = _open(path)
        try:
            stamps, rec, q, names = _joint_states(reader, topic, path)
            phase_ev = _strings(reader, phase_topic or "/phase", phase_topic is not None, path)
            demo_ev = _strings(reader, demo_topic or "/demo", demo_topic is not None, path)
        finally:
            reader.close()
    bad = np.argwhere(~np.isfinite(q))
    if bad.size:
        r, c = bad[0]
        raise KsError(f"message {r + 1} on '{topic}', joint '{names[c]}': non-finite value {q[r, c]}", path)
    if np.all(stamps == 0):
        stamps_ns = rec.copy()  # header stamps never set: fall back on the record times
        if notes is not None:
            notes.append(f"{path}: every JointState header stamp on '{topic}' is zero; used the bag's record times")
    else:
        stamps_ns = stamps
    # work in float seconds relative to the first stamp (absolute epoch seconds lose precision)
    ref = int(stamps_ns[0])
    offset = int(np.median(stamps_ns - rec))  # header clock minus record clock, ns
    stamps = (stamps_ns - ref) * 1e-9
    phase_t = [((ts + offset - ref) * 1e-9, s) for ts, s in phase_ev]
    side = read_sidecar(path)
    base = path.name if path.is_dir() else path.stem
    segments: list[tuple[float, float, dict[str, Any]]] = []
    if demo_ev:
        starts = [(ts + offset - ref) * 1e-9 for ts, _ in demo_ev]
        for k, (when, text) in enumerate(zip(starts, [s for _, s in demo_ev])):
            try:
                meta = json.loads(text) if text.strip() else {}
            except json.JSONDecodeError:
                meta = {"name": text.strip()}
            if not isinstance(meta, dict):
                meta = {"name": str(meta)}
            end = starts[k + 1] if k + 1 < len(starts) else np.inf
            segments.append((when, end, meta))
        before = int(np.sum(stamps < starts[0] - 1e-9))
        if before and notes is not None:
            notes.append(f"{path}: {before} JointState message(s) before the first '{demo_topic or '/demo'}' "
                         "message belong to no demonstration (ignored)")
    else:
        segments.append((-np.inf, np.inf, {}))
    per_demo = side.get("demos", {}) if isinstance(side.get("demos"), dict) else {}
    demos = []
    for k, (start, end, meta) in enumerate(segments):
        sel = (stamps >= start - 1e-9) & (stamps < end - 1e-9)
        if not np.any(sel):
            continue
        ts, qs = stamps[sel], q[sel]
        first = int(np.flatnonzero(sel)[0])
        check_time(ts, path, what="message", offset=first + 1)
        name = str(meta.get("name") or (f"{base}_{k:03d}" if len(segments) > 1 else base))
        merged = {**{kk: v for kk, v in side.items() if kk != "demos"}, **per_demo.get(name, {}), **meta}
        obj = object_meta(merged, path)
        t0, t1 = float(ts[0]), float(ts[-1])
        events = [(w, s) for w, s in phase_t if start - 1e-9 <= w < end]
        demos.append(Demonstration(
            name=name, t=ts - t0, q=qs, joints=tuple(names), object=obj.get("object", ""),
            object_size=obj.get("object_size", np.full(3, np.nan)), object_shape=obj.get("object_shape", ""),
            phases=_phases(events, t0, t1, path), source=str(path), fmt="bag",
        ))
    if not demos:
        raise KsError(f"no JointState messages inside the demonstrations of '{demo_topic or '/demo'}'", path)
    return demos


__all__ = ["read_bag", "JOINT_STATE", "STRING"]


# ----------------------------------------------------------------------------- writing


def write_bag(
    path: Path,
    demos: list[Demonstration],
    *,
    ros: int = 2,
    storage: str = "mcap",
    topic: str = "/joint_states",
    phase_topic: str | None = "/phase",
    demo_topic: str | None = "/demo",
    start_time: float = 1.7e9,
    gap: float = 1.0,
) -> Path:
    """Write demonstrations into one bag (what a teleoperation rig records), for sample data and tests.

    Parameters
    ----------
    path : a ``.bag`` file (``ros=1``) or a ROS 2 bag folder (``ros=2``); must not exist.
    demos : demonstrations (t in s from 0, q in rad, joint names).
    ros : 1 (ROS 1 Noetic) or 2 (ROS 2 Humble).
    storage : ``mcap`` or ``sqlite3`` (ROS 2 only).
    topic, phase_topic, demo_topic : topics (``None`` leaves a String topic out).
    start_time : stamp of the first sample (s since the epoch).
    gap : seconds between consecutive demonstrations.

    Header stamps and record times are equal. The demo topic carries one JSON message per
    demonstration at its first sample; the phase topic one message per phase start.
    """
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    String = store.types["std_msgs/msg/String"]
    serialize = store.serialize_ros1 if ros == 1 else store.serialize_cdr
    if ros == 1:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    empty = np.zeros(0)
    with writer:
        c_js = writer.add_connection(topic, JointState.__msgtype__, typestore=store)
        c_ph = writer.add_connection(phase_topic, String.__msgtype__, typestore=store) if phase_topic else None
        c_dm = writer.add_connection(demo_topic, String.__msgtype__, typestore=store) if demo_topic else None
        t_base = float(start_time)
        seq = 0
        for d in demos:
            ns0 = int(round(t_base * 1e9))
            events: list[tuple[int, Any, bytes]] = []
            if c_dm is not None:
                meta = {"name": d.name, "object": d.object, "object_shape": d.object_shape}
                if np.all(np.isfinite(d.object_size)):
                    meta["object_size"] = [float(v) for v in d.object_size]
                events.append((ns0, c_dm, serialize(String(data=json.dumps(meta)), String.__msgtype__)))
            if c_ph is not None:
                for name, (s, _e) in sorted(d.phases.items(), key=lambda kv: kv[1][0]):
                    events.append((ns0 + int(round(s * 1e9)), c_ph,
                                   serialize(String(data=name), String.__msgtype__)))
            names = list(d.joints)
            for k in range(d.n_samples):
                ns = ns0 + int(round(float(d.t[k]) * 1e9))
                stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
                header = Header(seq=seq, stamp=stamp, frame_id="") if ros == 1 else Header(stamp=stamp, frame_id="")
                seq += 1
                msg = JointState(header=header, name=names, position=np.ascontiguousarray(d.q[k], dtype=np.float64),
                                 velocity=empty, effort=empty)
                events.append((ns, c_js, serialize(msg, JointState.__msgtype__)))
            events.sort(key=lambda e: (e[0], e[1] is c_js))
            for ns, conn, data in events:
                writer.write(conn, ns, data)
            t_base += d.duration + gap
    return path


__all__ += ["write_bag"]

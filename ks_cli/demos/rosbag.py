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

The vectorised fast paths live in `ks_cli.demos.jointstate_fast`; `write_bag` (the inverse, for
sample data and tests) in `ks_cli.demos.rosbag_write`, re-exported here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.demos._mcap import norm_topic as _norm
from ks_cli.demos.csv import check_time, object_meta, read_sidecar
from ks_cli.demos.jointstate_fast import JOINT_STATE, STRING
from ks_cli.demos.jointstate_fast import fast_joint_states as _fast_joint_states
from ks_cli.demos.jointstate_fast import read_mcap_fast as _read_mcap_fast
from ks_cli.demos.model import PHASE_NAMES, Demonstration
from ks_cli.demos.rosbag_write import write_bag
from ks_cli.errors import KsError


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


__all__ = ["read_bag", "write_bag", "JOINT_STATE", "STRING"]

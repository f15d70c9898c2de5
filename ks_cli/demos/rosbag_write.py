"""Writing demonstrations into a ROS 1 or ROS 2 bag, as a teleoperation rig records them.

The inverse of `ks_cli.demos.rosbag.read_bag` (same topics and JSON demo messages), through
``rosbags``; used by the sample data generator, the tests and the ingest benchmark.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.demos.model import Demonstration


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


__all__ = ["write_bag"]

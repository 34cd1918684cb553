"""/tf in a bag: tf2_msgs/msg/TFMessage, serialized by rosbags (tf2_msgs has no wheel for rclpy).

The recorder writes one TFMessage per recorded state, stamped with it, from the link transforms
of core.urdf.LinkTransforms, at most `tf_frequency` a second of state time (TfThrottle). Its
definition is the upstream TFMessage.msg, shipped in bag/share/ (msgdefs finds it there when
no tf2_msgs package is installed); the types it uses
(geometry_msgs, std_msgs) are the installed ones, as rosbag2 would write them.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ['TF_NAME', 'TF_TYPE', 'TfThrottle', 'tf_message', 'typestore']

#: Relative, as the recorder's other topics: /tf in the root namespace, /arm1/tf in /arm1.
TF_NAME = 'tf'
TF_TYPE = 'tf2_msgs/msg/TFMessage'

_TYPES: Any = None


class TfThrottle:
    """Which states get a /tf: the first in each 1/frequency interval of state time.

    The intervals are fixed on the time axis, so states on a control grid as fine as the
    interval each get one, and a 1 kHz grid at 200 Hz gets every fifth. 0 Hz: every state.
    robot_state_publisher bounds /tf the same way (its publish_frequency): a viewer needs no
    more, and at 1 kHz the forward kinematics of every state was half the recorder's CPU.
    """

    def __init__(self, frequency: float) -> None:
        if not frequency >= 0.0:
            raise ValueError(f'tf_frequency: must be >= 0 Hz, got {frequency!r}')
        self.interval_ns = int(round(1e9 / frequency)) if frequency > 0 else 0
        self.last: int | None = None

    def due(self, stamp_ns: int) -> bool:
        if not self.interval_ns:
            return True
        bucket = stamp_ns // self.interval_ns
        if bucket == self.last:
            return False
        self.last = bucket
        return True


def typestore() -> Any:
    """rosbags' Jazzy type store (built once): what /tf and offline bags serialise with."""
    global _TYPES
    if _TYPES is None:
        from rosbags.typesys import Stores, get_typestore
        _TYPES = get_typestore(Stores.ROS2_JAZZY)
    return _TYPES


def tf_message(stamp_ns: int, transforms: Sequence[tuple[str, str, np.ndarray, np.ndarray]]) -> bytes:
    """CDR bytes of a TFMessage: one TransformStamped per (parent, child, xyz, quaternion xyzw)."""
    ts = typestore()
    t = ts.types
    stamp = t['builtin_interfaces/msg/Time'](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    msgs = [t['geometry_msgs/msg/TransformStamped'](
        header=t['std_msgs/msg/Header'](stamp=stamp, frame_id=parent), child_frame_id=child,
        transform=t['geometry_msgs/msg/Transform'](
            translation=t['geometry_msgs/msg/Vector3'](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=t['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                       w=float(q[3]))))
        for parent, child, p, q in transforms]
    return bytes(ts.serialize_cdr(t[TF_TYPE](transforms=msgs), TF_TYPE))

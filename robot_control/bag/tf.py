"""/tf in a bag: tf2_msgs/msg/TFMessage, serialized by rosbags (tf2_msgs has no wheel for rclpy).

The recorder writes one TFMessage per recorded state, stamped with it, from the link transforms
of core.urdf.LinkTransforms. Its definition is the upstream TFMessage.msg, shipped in
bag/share/ (msgdefs finds it there when no tf2_msgs package is installed); the types it uses
(geometry_msgs, std_msgs) are the installed ones, as rosbag2 would write them.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ['TF_NAME', 'TF_TYPE', 'tf_message', 'typestore']

#: Relative, as the recorder's other topics: /tf in the root namespace, /arm1/tf in /arm1.
TF_NAME = 'tf'
TF_TYPE = 'tf2_msgs/msg/TFMessage'

_TYPES: Any = None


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

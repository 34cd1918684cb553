"""Bags of offline runs in the stack's layout: what `robot-control study ... --bags DIR` writes.

An offline run (core.simulate's SimResult, sampled at the control rate) becomes the topics a
lockstep run records, with the stack's types, QoS metadata and sim-time stamps from 0:
`joint_states` (its effort is the torque applied over the step before the state, as the plant
publishes it), `effort_controller/commands` (labelled with the state's stamp),
`desired_trajectory`, the controller's `tracking_error`, `robot_description` and `tf` (the
recorder's per-state link transforms). A `run/overrides.yaml` names the law, the case and the
model error, as the runner's does. So `robot-control report`, `bag info` and Foxglove read a
lecture case with no stack running. No DDS: the messages are serialised by rosbags, as the
recorder's /tf is, since rclpy's serialize_message appends 4 bytes to a JointTrajectory that a
DDS writer does not send (rosbags then refuses it).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robot_control.bag import BagWriter, QosProfile
from robot_control.bag.tf import TF_NAME, TF_TYPE, tf_message, typestore
from robot_control.bag.writer import dump_yaml
from robot_control.core.pairing import stamp_label
from robot_control.core.simulate import SimResult
from robot_control.ros.names import (
    COMMAND_PUB_QOS,
    COMMAND_TOPIC,
    ROBOT_DESCRIPTION_NAME,
    ROBOT_DESCRIPTION_QOS,
    SETPOINT_QOS,
    SETPOINT_TOPIC,
    STATE_PUB_QOS,
    STATE_TOPIC,
    TRACKING_ERROR_TOPIC,
)

__all__ = ['OFFLINE_TIMING', 'write_offline_bag']

#: The timing mode the bag's overlay names (the report's legend says it).
OFFLINE_TIMING = 'offline sampled'


def write_offline_bag(path: str | Path, result: SimResult, joints: Sequence[str], description: str,
                      run: Mapping[str, Any]) -> Path:
    """Write `result` as a bag at `path` (which must not exist). `run` holds the overlay's
    'law', 'case' and 'model_error' ({'mass': .., 'com': ..}); `description` is the URDF."""
    from robot_control.core.urdf import LinkTransforms
    path = Path(path)
    joints = list(joints)
    links = LinkTransforms(description)
    stamps = np.round(np.asarray(result.t) * 1e9).astype(np.int64)
    topics = {STATE_TOPIC: ('sensor_msgs/msg/JointState', STATE_PUB_QOS),
              COMMAND_TOPIC: ('std_msgs/msg/Float64MultiArray', COMMAND_PUB_QOS),
              SETPOINT_TOPIC: ('trajectory_msgs/msg/JointTrajectory', SETPOINT_QOS),
              TRACKING_ERROR_TOPIC: ('sensor_msgs/msg/JointState', STATE_PUB_QOS),
              '/' + ROBOT_DESCRIPTION_NAME: ('std_msgs/msg/String', ROBOT_DESCRIPTION_QOS)}
    ts = typestore()
    t = ts.types

    def ser(msg: Any, type_name: str) -> bytes:
        return bytes(ts.serialize_cdr(msg, type_name))

    def header(ns: int) -> Any:
        return t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id='')

    def state(ns: int, q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> bytes:
        msg = t['sensor_msgs/msg/JointState'](header=header(ns), name=joints, position=np.array(q, float),
                                               velocity=np.array(qd, float), effort=np.array(effort, float))
        return ser(msg, 'sensor_msgs/msg/JointState')

    def command(ns: int, tau: np.ndarray) -> bytes:   # as ros.messages.command_msg: labelled with the state
        n = len(tau)
        layout = t['std_msgs/msg/MultiArrayLayout'](dim=[t['std_msgs/msg/MultiArrayDimension'](
            label=stamp_label(ns), size=n, stride=n)], data_offset=0)
        return ser(t['std_msgs/msg/Float64MultiArray'](layout=layout, data=np.array(tau, float)),
                   'std_msgs/msg/Float64MultiArray')

    def setpoint(ns: int, k: int) -> bytes:   # as ros.messages.setpoint_msg: one point, at the stamp
        point = t['trajectory_msgs/msg/JointTrajectoryPoint'](
            positions=np.array(result.q_d[k], float), velocities=np.array(result.qd_d[k], float),
            accelerations=np.array(result.qdd_d[k], float), effort=np.zeros(0),
            time_from_start=t['builtin_interfaces/msg/Duration'](sec=0, nanosec=0))
        msg = t['trajectory_msgs/msg/JointTrajectory'](header=header(ns), joint_names=joints, points=[point])
        return ser(msg, 'trajectory_msgs/msg/JointTrajectory')

    with BagWriter(path, max_chunk_age_s=None) as bag:
        for topic, (type_name, qos) in topics.items():
            bag.add_topic(topic, type_name, [QosProfile.from_rclpy(qos)])
        bag.add_topic('/' + TF_NAME, TF_TYPE, [QosProfile()])
        bag.write('/' + ROBOT_DESCRIPTION_NAME, ser(t['std_msgs/msg/String'](data=description),
                                                    'std_msgs/msg/String'), 0, 0)
        zero = np.zeros(len(joints))
        for k, ns in enumerate(int(s) for s in stamps):
            q, qd, tau = result.q[k], result.qd[k], result.tau[k]
            applied = result.tau[k - 1] if k else zero   # held over the step before this state
            bag.write(SETPOINT_TOPIC, setpoint(ns, k), ns, ns)
            bag.write(STATE_TOPIC, state(ns, q, qd, applied), ns, ns)
            bag.write('/' + TF_NAME, tf_message(ns, links.of(joints, q)), ns, ns)
            bag.write(COMMAND_TOPIC, command(ns, tau), ns, ns)
            bag.write(TRACKING_ERROR_TOPIC, state(ns, result.q_d[k] - q, result.qd_d[k] - qd, tau), ns, ns)
    overlay = {'/**': {'ros__parameters': {'case': run.get('case') or '', 'controller': {
        'law': run['law'], 'model_error': dict(run.get('model_error') or {})}}},
        '/**/sim_plant': {'ros__parameters': {'plant': {'timing': OFFLINE_TIMING}}}}
    (path / 'run').mkdir()
    (path / 'run' / 'overrides.yaml').write_text(dump_yaml(overlay))
    return path

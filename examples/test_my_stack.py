"""A user's own tests of the stack, with robot_control.testing: no launch file, no ROS install.

Each test starts real nodes as processes on a private loopback-only domain (its own
ROS_DOMAIN_ID, released at the end), talks to them from a test node in this process, and
stops them with the runner's ending (the bag is finalised). CI runs this file::

    .venv/bin/python -m pytest -q examples
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from robot_control.core.trajectory import Setpoint
from robot_control.ros.messages import command_stamp, ns_stamp, setpoint_msg
from robot_control.ros.names import SETPOINT_QOS, SETPOINT_TOPIC, STATE_QOS, STATE_TOPIC
from robot_control.testing import (
    Stack,
    ros_stack,  # noqa: F401  (the fixture; in your conftest.py as a rule)
    wait_until,
)

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
CONTROLLER = 'computed_torque_controller'
pytestmark = pytest.mark.stack  # starts processes: not in the fast tier (-m 'not stack')


def test_computed_torque_tracks_the_fast_case(tmp_path: Path) -> None:
    """The whole stack, as `robot-control run` starts it, with a parameter checked before the
    first step; tracking asserted from the bag."""
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10, com_error=0.05,
               bag=tmp_path / 'bag', hold=True) as stack:      # hold: the plant waits for release()
        assert stack.node.get_parameters(CONTROLLER,
                                         ['controller.law']) == {'controller.law': 'computed_torque'}
        (result,) = stack.node.set_parameters(CONTROLLER, {'plant.rate_hz': 100.0})
        assert not result.successful and 'read-only at runtime' in result.reason
        stack.release()
        stack.wait_done()               # the plant ran the case; every node stopped; the bag is finalised
        tracking = stack.tracking()     # from the bag (robot_control.results.analysis.load_run)
        assert tracking['steps'] == 401
        assert tracking['max_tip_error'] < 5e-4        # m: 3.2e-4 sampled, the lecture's ~1e-4 order
        assert stack.stats['sim_plant']['safe_steps'] == 0
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()


def test_the_controller_answers_my_state(ros_stack: Callable[..., Stack]) -> None:  # noqa: F811
    """One node of the stack (the controller); this test plays the trajectory publisher and the plant."""
    stack = ros_stack(CONFIG, mode='realtime', realtime_priority=0, nodes=[CONTROLLER])
    joints = list(stack.model.joint_names)
    setpoints = stack.node.publisher(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
    states = stack.node.publisher(JointState, STATE_TOPIC, STATE_QOS)
    stack.node.wait_matched(setpoints, states, stack.commands, stack.errors)
    t_ns = 1_000_000_000
    setpoints.publish(setpoint_msg(t_ns, joints,
                                   Setpoint(1.0, np.array([0.3, 1.2]), np.zeros(2), np.zeros(2))))
    state = JointState(name=joints, position=[0.29, 1.21], velocity=[0.0, 0.0], effort=[0.0, 0.0])
    state.header.stamp = ns_stamp(t_ns)

    def answer() -> Any:   # the state again until the setpoint is in force (no setpoint: no command)
        states.publish(state)
        return [m for m in stack.commands.msgs if command_stamp(m) == t_ns]
    command = wait_until(answer, 10.0, 'a command for my state', poll=0.1)[0]
    assert len(command.data) == 2 and np.all(np.isfinite(command.data))
    error = stack.errors.wait_count(1, timeout=10.0)[0]   # ~/tracking_error: position = e = q_d - q
    assert np.allclose(error.position, [0.01, -0.01])

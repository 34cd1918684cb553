"""The stack as a citizen of the ROS 2 graph: namespaces, remaps and the user's domain.

Every run here is loopback-only (the runner sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST);
the domains are allocated by the test, so they are private to it.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from support.stack import CONFIG, CONTROLLER, REPO, START_TIMEOUT, Launcher, TestNode, wait_until

from robot_control.bag import BagReader
from robot_control.core.trajectory import Setpoint
from robot_control.ros import env as ros_env
from robot_control.ros.messages import command_stamp, setpoint_msg
from robot_control.ros.names import COMMAND_QOS, SETPOINT_QOS, STATE_QOS

RUN_TIMEOUT = 300


def _env(domain: int | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    if domain is not None:
        env['ROS_DOMAIN_ID'] = str(domain)
    return env


def _run(bag: Path, *extra: str, domain: int | None = None) -> subprocess.Popen[str]:
    cmd = [sys.executable, '-m', 'robot_control.cli.main', 'run', str(CONFIG), '--case', 'fast', '--mode',
           'lockstep',
           '--mass-error', '0.1', '--com-error', '0.05', '--bag', str(bag), '--json', *extra]
    return subprocess.Popen(cmd, cwd=REPO, env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def test_two_namespaced_stacks_on_one_domain_each_track_as_alone(tmp_path: Path) -> None:
    domain = ros_env.allocate_domain_id()
    try:
        procs = {ns: _run(tmp_path / ns, '--namespace', ns, '--domain-id', str(domain))
                 for ns in ('arm1', 'arm2')}
        outs = {ns: p.communicate(timeout=RUN_TIMEOUT) for ns, p in procs.items()}
    finally:
        ros_env.release_domain_id(domain)
    for ns, (out, err) in outs.items():
        assert procs[ns].returncode == 0, err[-2000:] + out[-3000:]
        s = json.loads(out)
        assert s['domain_id'] == domain and s['namespace'] == f'/{ns}'
        # lockstep, bit for bit the offline simulation, as when it runs alone
        assert s['offline_max_abs_diff']['q'] == 0.0 and s['offline_max_abs_diff']['tau'] == 0.0, s
        assert s['offline_max_abs_diff']['steps_compared'] == 401
        assert s['messages']['all_recorded'], s['messages']
        assert s['health']['verdict'] == 'ok', s['health']
        with BagReader(tmp_path / ns) as bag:
            topics = set(bag.topics)
        assert topics and all(t.startswith(f'/{ns}/') for t in topics), topics
        assert f'/{ns}/joint_states' in topics and f'/{ns}/clock' in topics
        assert f'domain {domain} namespace /{ns}' in err


def test_runner_honours_the_users_domain_and_refuses_domain_0(tmp_path: Path) -> None:
    domain = ros_env.allocate_domain_id()
    try:
        p = _run(tmp_path / 'bag', '--no-compare', domain=domain)
        out, err = p.communicate(timeout=RUN_TIMEOUT)
    finally:
        ros_env.release_domain_id(domain)
    assert p.returncode == 0, err[-2000:]
    assert json.loads(out)['domain_id'] == domain
    start = [ln for ln in err.splitlines() if ln.startswith('robot-control run: domain')]
    assert start and (f'ROS_DOMAIN_ID={domain} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST '
                      'robot-control topic list' in start[0]), err
    p0 = _run(tmp_path / 'bag0', domain=0)
    out0, err0 = p0.communicate(timeout=60)
    assert p0.returncode == 2, err0
    lines = [ln for ln in err0.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'ROS_DOMAIN_ID' in lines[0] and '0 is the shared default' in lines[0], err0
    assert not (tmp_path / 'bag0').exists()


def test_a_namespaced_controller_uses_its_namespace_topics(launch: Launcher, ros: TestNode) -> None:
    """`-r __ns:=/left` moves the controller's topics: it answers /left/joint_states with
    /left/effort_controller/commands, and ignores /joint_states."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from robot_control.ros.messages import ns_stamp
    launch.start('computed_torque_controller', CONTROLLER, '-r', '__ns:=/left', '-p',
                 'wait_for_subscribers:=1')
    cmds = ros.collect(Float64MultiArray, '/left/effort_controller/commands', COMMAND_QOS)
    root_cmds = ros.collect(Float64MultiArray, '/effort_controller/commands', COMMAND_QOS)
    sp_pub = ros.publisher(JointTrajectory, '/left/desired_trajectory', SETPOINT_QOS)
    st_pub = ros.publisher(JointState, '/left/joint_states', STATE_QOS)
    root_pub = ros.publisher(JointState, '/joint_states', STATE_QOS)
    wait_until(lambda: sp_pub.get_subscription_count() and st_pub.get_subscription_count()
               and ros.node.count_subscribers('/left/effort_controller/commands') >= 1
               and ros.node.count_publishers('/left/effort_controller/commands') >= 1, START_TIMEOUT,
               'the namespaced controller')
    t0 = 10_000_000_000
    for k in range(10):
        sp = Setpoint(0.0, np.array([0.1, 0.2]), np.zeros(2), np.zeros(2))
        sp_pub.publish(setpoint_msg(t0 + k * 5_000_000, ['joint1', 'joint2'], sp))
    wait_until(lambda: True, 0.2, '')

    def state(ns: int) -> JointState:
        m = JointState()
        m.header.stamp = ns_stamp(ns)
        m.name, m.position, m.velocity = ['joint1', 'joint2'], [0.1, 0.2], [0.0, 0.0]
        return m
    import time
    time.sleep(0.5)
    root_pub.publish(state(t0))
    st_pub.publish(state(t0 + 5_000_000))
    got = cmds.wait_count(1, 10.0, 'a command on /left/effort_controller/commands')
    assert command_stamp(got[0]) == t0 + 5_000_000
    time.sleep(0.5)
    assert len(cmds) == 1 and len(root_cmds) == 0


def test_a_setpoint_from_a_default_qos_publisher_reaches_the_controller(launch: Launcher,
                                                                        ros: TestNode) -> None:
    """`ros2 topic pub` publishes reliable, volatile, keep-last 10 (rclpy's QoSProfile(depth=10)).
    Before, the controller asked for transient-local and such a writer never matched it."""
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from robot_control.ros.messages import joint_state_msg
    launch.start('computed_torque_controller', CONTROLLER, '-r', '__ns:=/dflt', '-p',
                 'wait_for_subscribers:=1')
    cmds = ros.collect(Float64MultiArray, '/dflt/effort_controller/commands', COMMAND_QOS)
    sp_pub = ros.publisher(JointTrajectory, '/dflt/desired_trajectory', QoSProfile(depth=10))
    st_pub = ros.publisher(JointState, '/dflt/joint_states', STATE_QOS)
    wait_until(lambda: sp_pub.get_subscription_count() >= 1 and st_pub.get_subscription_count() >= 1
               and ros.node.count_publishers('/dflt/effort_controller/commands') >= 1, START_TIMEOUT,
               'the controller to match a default-QoS setpoint publisher')
    t0, q = 20_000_000_000, np.array([0.1, 0.2])
    sp_pub.publish(setpoint_msg(t0, ['joint1', 'joint2'], Setpoint(0.0, q + 0.01, np.zeros(2), np.zeros(2))))
    import time
    time.sleep(0.3)
    st_pub.publish(joint_state_msg(t0, ['joint1', 'joint2'], q, np.zeros(2), np.zeros(2)))
    got = cmds.wait_count(1, 10.0, 'a command answering the state')
    assert command_stamp(got[0]) == t0
    assert np.all(np.array(got[0].data) != 0.0)  # it tracks the 0.01 rad error: the setpoint was taken


def test_a_renamed_controller_is_recorded_under_its_name(tmp_path: Path) -> None:
    """`-r __node:=left_arm_controller` on the controller alone: the recorder, told its name
    (`controller_name`), records that controller's ~/tracking_error, not the default's."""
    from robot_control.testing import Stack
    nodes = ['sim_plant', 'trajectory_publisher', 'bag_recorder']
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', nodes=nodes, hold=True,
               bag=tmp_path / 'bag', work_dir=tmp_path / 'w',
               params={'bag_recorder': {'controller_name': 'left_arm_controller'}}) as stack:
        # it waits for the recorder's reader of its tracking error, as the runner's controller does
        stack.add_controller('left_arm_controller', autostart=True,
                             params={'wait_for_tracking_subscribers': 1})
        stack.release()
        stack.wait_done()
    with BagReader(tmp_path / 'bag') as reader:
        counts = {t: sum(1 for _ in reader.messages(t)) for t in reader.topics}
    assert counts.get('/left_arm_controller/tracking_error', 0) >= 400, counts
    assert '/computed_torque_controller/tracking_error' not in counts
    assert counts['/joint_states'] == 401 and counts['/effort_controller/commands'] >= 400, counts

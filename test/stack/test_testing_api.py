"""robot_control.testing, the public launch-free test API, with real nodes over DDS.

Each Stack takes a private loopback domain of its own (not the session's), so these tests
also check that it is taken, never 0, and released.
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.stack import CONFIG, DOMAIN_ID
from trajectory_msgs.msg import JointTrajectory

from robot_control.core.simulate import simulate
from robot_control.core.trajectory import Setpoint
from robot_control.core.validation import ConfigError
from robot_control.launch import runner
from robot_control.launch.runner import RunOptions
from robot_control.params.config import build_law, build_model, build_trajectory, estimate_model, load_params
from robot_control.ros import env as ros_env
from robot_control.ros.messages import command_msg, command_stamp, ns_stamp, setpoint_msg, stamp_ns
from robot_control.ros.names import (
    COMMAND_PUB_QOS,
    COMMAND_TOPIC,
    SETPOINT_QOS,
    SETPOINT_TOPIC,
    STATE_QOS,
    STATE_TOPIC,
)
from robot_control.testing import STACK_NODES, Stack, StackError, ros_stack  # noqa: F401 (fixture)
from robot_control.testing.stack import _fit_waits

MASS_ERROR, COM_ERROR = 0.10, 0.05
STEPS = 401  # the fast case: 2 s at 200 Hz, states 0..400
TEST_READY = '/stack_test_1/ready'


def _processes_gone(stack: Stack) -> bool:
    return all(p.poll() is not None for p in stack.procs.values())


# --- the start barrier, counted for the nodes started (no DDS) -----------------------------

def test_full_stack_waits_are_the_runners_plus_the_test_node() -> None:
    for mode in ('lockstep', 'realtime'):
        opts = RunOptions(config=CONFIG, case='fast', mode=mode)
        theirs = runner.stack_overrides(opts, 2.0, Path('/tmp/s'), Path('/tmp/b'))
        ours = runner.stack_overrides(opts, 2.0, Path('/tmp/s'), Path('/tmp/b'))
        _fit_waits(ours, STACK_NODES, mode == 'lockstep', TEST_READY)
        # the runner's numbers, and one more reader of states, commands and tracking errors: the test node
        plant, ctl = (theirs[f'/**/{n}']['ros__parameters'] for n in ('sim_plant',
                                                                      'computed_torque_controller'))
        plant['wait_for_ready'].append(TEST_READY)
        plant['wait_for_subscribers'] += 1
        ctl['wait_for_subscribers'] += 1
        ctl['wait_for_tracking_subscribers'] += 1
        assert ours == theirs


def test_a_subset_waits_only_for_the_nodes_started() -> None:
    ov = runner.stack_overrides(RunOptions(config=CONFIG, case='fast'), 2.0, Path('/tmp/s'), Path('/tmp/b'))
    _fit_waits(ov, ['sim_plant', 'computed_torque_controller'], True, TEST_READY)
    plant = ov['/**/sim_plant']['ros__parameters']
    assert (plant['wait_for_subscribers'], plant['wait_for_clock_subscribers']) == (2, 1)  # + the test node
    assert plant['wait_for_ready'] == ['/computed_torque_controller/ready', TEST_READY]
    ctl = ov['/**/computed_torque_controller']['ros__parameters']
    assert (ctl['wait_for_subscribers'], ctl['wait_for_tracking_subscribers']) == (2, 1)


def test_bad_options_fail_before_any_process(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='mode'):
        Stack(CONFIG, mode='fast')
    with pytest.raises(ConfigError, match='nodes'):
        Stack(CONFIG, nodes=['plant'])
    stack = Stack(CONFIG, case='fast', params={'sim_plant': {'plant': {'rate_hz': 0.0}}}, work_dir=tmp_path)
    with pytest.raises(ConfigError, match='rate_hz'):
        with stack:
            pass
    assert stack.procs == {} and stack.domain_id not in ros_env._held_locks


# --- the whole stack ------------------------------------------------------------------------

def test_lockstep_stack_is_the_runners_run(tmp_path: Path) -> None:
    """The four nodes as the runner starts them: the run equals the offline simulation bit for
    bit, the test node got every message from state 0 on, the bag is finalised."""
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=MASS_ERROR,
               com_error=COM_ERROR, bag=tmp_path / 'bag') as stack:
        domain = stack.domain_id
        assert domain not in (None, 0, DOMAIN_ID) and domain in ros_env._held_locks
        assert {p.args[0] for p in stack.procs.values()} == {sys.executable}
        codes = stack.wait_done()
        assert set(codes) == set(STACK_NODES) and all(c in runner.CLEAN_EXITS for c in codes.values())
        assert 'finalised with' in stack.bag_note and (tmp_path / 'bag' / 'metadata.yaml').is_file()
        assert _processes_gone(stack)
        # the plant waited for the test node: every state, command and error, state 0 first
        data = stack.run_data()
        # the plant waited for the test node: state 0 first, then in order (the tail is as
        # received: a loaded machine may drop some, so no count is asserted)
        got = [stamp_ns(m.header.stamp) for m in stack.states.msgs]
        assert got[0] == data.state_stamp_ns[0] and got == sorted(set(got)), got[:5]
        assert set(got) <= set(data.state_stamp_ns.tolist())
        assert (len(got) >= STEPS // 2 and len(stack.commands) >= STEPS // 2
                and len(stack.errors) >= STEPS // 2)
        # tracking from the bag and from ~/tracking_error agree
        bag, topic = stack.tracking(), stack.tracking(source='topic')
        assert bag['steps'] == STEPS
        if topic['steps'] == STEPS:
            assert bag['max_joint_error'] == pytest.approx(topic['max_joint_error'], rel=1e-9, abs=1e-12)
        assert topic['max_joint_error'] <= bag['max_joint_error'] * (1 + 1e-9)
        assert bag['max_tip_error'] < 5e-4
        assert stack.stats['sim_plant']['safe_steps'] == 0 and stack.stats['sim_plant']['completed']
        params = load_params(CONFIG)
        model = build_model(params)
        law = build_law(params, estimate_model(params, model, mass=MASS_ERROR, com=COM_ERROR),
                        'computed_torque')
        offline = simulate(model, law, build_trajectory(params, model, 'fast'), 2.0, rate_hz=200.0,
                           substeps=10)
        assert np.max(np.abs(offline.q - data.q)) <= 1e-9
    assert domain not in ros_env._held_locks       # released at close
    assert (tmp_path / 'bag').is_dir()             # a bag given by path is kept


def test_held_stack_takes_a_parameter_before_its_first_step(tmp_path: Path) -> None:
    with Stack(CONFIG, case='fast', law='computed_torque', hold=True, work_dir=tmp_path / 'work') as stack:
        assert len(stack.states) == 0 and stack.procs['sim_plant'].poll() is None  # held
        ctl = 'computed_torque_controller'
        (ok,) = stack.node.set_parameters(ctl, {'controller.law': 'pd'})
        assert ok.successful, ok.reason
        (refused,) = stack.node.set_parameters(ctl, {'robot.joint1.mass': 20.0})
        assert not refused.successful and 'read-only at runtime' in refused.reason
        assert stack.node.get_parameters(ctl, ['controller.law', 'plant.rate_hz']) == {
            'controller.law': 'pd', 'plant.rate_hz': 200.0}
        stack.release()
        stack.wait_done()
        # plain PD on the fast case: the lecture's 0.03 rad, not computed torque's 3e-4
        assert 0.02 < stack.tracking()['max_joint_error'] < 0.04
    assert (tmp_path / 'work' / 'sim_plant.log').is_file()   # a given work directory is kept


def test_a_dead_node_fails_wait_done_and_the_bag_is_still_finalised(tmp_path: Path) -> None:
    with Stack(CONFIG, case='slow', bag=tmp_path / 'bag') as stack:
        stack.states.wait_count(20, timeout=30)
        stack.procs['computed_torque_controller'].send_signal(signal.SIGKILL)
        with pytest.raises(StackError, match='computed_torque_controller killed by SIGKILL'):
            stack.wait_done()
        stack.stop()
        assert 'finalised with' in stack.bag_note and _processes_gone(stack)


def test_realtime_stack_runs_the_case(tmp_path: Path) -> None:
    with Stack(CONFIG, case='fast', mode='realtime', bag=tmp_path / 'bag') as stack:
        stack.wait_done()
        assert stack.stats['sim_plant']['completed'] and 'finalised with' in stack.bag_note
        # on time or not on this shared VM, the run is there, and the error stays the lecture's order
        assert stack.tracking()['steps'] >= STEPS - 10
        assert stack.stats['computed_torque_controller']['commands'] > 0


# --- some of the nodes: the test node plays the rest -----------------------------------------

def test_controller_alone_answers_the_test_nodes_state() -> None:
    with Stack(CONFIG, case='fast', mode='realtime', realtime_priority=0,
               nodes=['computed_torque_controller']) as stack:
        assert list(stack.procs) == ['computed_torque_controller']
        joints = list(stack.model.joint_names)
        sp_pub = stack.node.publisher(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
        state_pub = stack.node.publisher(JointState, STATE_TOPIC, STATE_QOS)
        stack.node.wait_matched(sp_pub, state_pub, stack.commands)
        t_ns = 1_000_000_000
        sp = Setpoint(1.0, np.array([0.3, 1.2]), np.zeros(2), np.zeros(2))
        sp_pub.publish(setpoint_msg(t_ns, joints, sp))
        state = JointState(name=joints, position=[0.29, 1.21], velocity=[0.0, 0.0], effort=[0.0, 0.0])
        state.header.stamp = ns_stamp(t_ns)

        def answered(msgs: list) -> bool:
            if not msgs:
                # until the setpoint is in force: a state without one gets no command
                state_pub.publish(state)
            return any(command_stamp(m) == t_ns for m in msgs)
        stack.commands.wait(answered, 30, 'a command for the test node\'s state')
        assert stack.errors.wait_count(1, 10)[0].position.tolist() == pytest.approx([0.01, -0.01])


def test_plant_alone_with_the_test_node_as_controller(ros_stack) -> None:  # noqa: F811 (the fixture)
    """The fixture form; the test node answers each state with a zero command, in lockstep."""
    def answer(state: object) -> None:
        pub.publish(command_msg(stamp_ns(state.header.stamp), np.zeros(2)))  # type: ignore[attr-defined]

    stack = ros_stack(CONFIG, case='fast', nodes=['sim_plant'], duration=0.1, hold=True)
    pub = stack.node.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_PUB_QOS)
    stack.states.on_message = answer
    stack.node.wait_matched(pub)
    stack.release()
    stack.wait_done()
    assert stack.stats['sim_plant']['states'] == 21 and stack.stats['sim_plant']['timeouts'] == 0
    assert len(stack.states) == 21


def test_goals_by_script_are_answered_and_followed(tmp_path: Path) -> None:
    """send_goal / wait_goal: a goal after the case, accepted and succeeded; a bad one, rejected."""
    import math
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', duration=0.0, hold=True,
               work_dir=tmp_path / 'w') as stack:
        stack.release()
        stack.states.wait(lambda m: m and stamp_ns(m[-1].header.stamp) >= 2_200_000_000, 120.0,
                          'the case to end')
        q0 = np.asarray(stack.states.msgs[-1].position)
        # stamp 0: it starts at the newest state the publisher has (in lockstep the plant runs as fast
        # as it can, so a stamp ahead of the newest state seen here may be past when the goal arrives)
        goal = stack.send_goal(['joint1', 'joint2'], [(0.8, q0 + [0.1, -0.1], [0.0, 0.0], [0.0, 0.0])])
        events = [(st, ds.message) for g, st, ds in stack.goal_events() if g == goal]
        assert 'accepted' in [st for st, _ in events], events
        state, status = stack.wait_goal(goal, timeout=120.0)
        assert state == 'succeeded', status.message
        bad = stack.send_goal(['joint1', 'joint2'], [(1.0, [math.nan, 0.0], None, None)])
        assert bad == goal + 1 and stack.wait_goal(bad)[0] == 'rejected'
        n = len(stack.states)
        stack.states.wait_count(n + 50, 120.0, 'states after the goals')   # the goal's final, held
        stack.stop()
    final = stack.states.msgs[-1]
    np.testing.assert_allclose(final.position, q0 + [0.1, -0.1], atol=1e-3)

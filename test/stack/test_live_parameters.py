"""Live parameters: `set_parameters` on the running controller and plant (real nodes over DDS).

A valid set is in force at the next step (the controller's next command is the offline law
with the new parameters); an invalid or read-only one is refused with a one-line reason and
changes nothing (same command for the same input, `get_parameters` still gives the old value).
The test process's node plays the rest of the stack and calls the nodes' parameter services.
"""
from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.stack import CONFIG, CONTROLLER, PLANT, START_TIMEOUT, Launcher, TestNode, class_rig, wait_until
from trajectory_msgs.msg import JointTrajectory

from robot_control.core.trajectory import Setpoint
from robot_control.params.config import build_law, build_model, estimate_model, load_params, with_changes
from robot_control.ros.messages import command_stamp, ns_stamp, setpoint_msg
from robot_control.ros.names import (
    COMMAND_QOS,
    COMMAND_TOPIC,
    SETPOINT_QOS,
    SETPOINT_TOPIC,
    STATE_QOS,
    STATE_TOPIC,
)

JOINTS = ['joint1', 'joint2']
PERIOD_NS = 5_000_000
REPLY_TIMEOUT = 10.0
READ_ONLY = 'read-only at runtime: restart the node'


class ParamClient:
    """rcl_interfaces parameter services of one node, called from the test node."""

    def __init__(self, ros: TestNode, node_name: str) -> None:
        n = ros.node
        self.set_cli = n.create_client(SetParameters, f'/{node_name}/set_parameters')
        self.atomic_cli = n.create_client(SetParametersAtomically, f'/{node_name}/set_parameters_atomically')
        self.get_cli = n.create_client(GetParameters, f'/{node_name}/get_parameters')
        for cli in (self.set_cli, self.atomic_cli, self.get_cli):
            assert cli.wait_for_service(timeout_sec=START_TIMEOUT), f'{node_name}: no {cli.srv_name}'

    @staticmethod
    def _call(cli: Any, request: Any) -> Any:
        fut = cli.call_async(request)
        wait_until(fut.done, REPLY_TIMEOUT, f'a reply from {cli.srv_name}')
        return fut.result()

    def set_one(self, name: str, value: Any) -> SetParametersResult:
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        (result,) = self._call(self.set_cli, req).results
        return result

    def set_atomically(self, values: dict[str, Any]) -> SetParametersResult:
        params = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return self._call(self.atomic_cli, SetParametersAtomically.Request(parameters=params)).result

    def get(self, name: str) -> Any:
        (value,) = self._call(self.get_cli, GetParameters.Request(names=[name])).values
        v = parameter_value_to_python(value)
        return list(v) if not isinstance(v, (str, bool, int, float)) else v


def assert_refused(result: SetParametersResult, *fragments: str) -> None:
    assert not result.successful, 'an invalid set was accepted'
    assert '\n' not in result.reason and result.reason, repr(result.reason)
    for f in fragments:
        assert f in result.reason, result.reason


# =============================================================================================
# computed_torque_controller
# =============================================================================================

SP_T0_NS = 10_000_000_000
N_SETPOINTS = 200                       # 1 s of stamps: the controller prunes only older ones
#: One setpoint for every stamp, so the command depends on the law and the state alone.
SETPOINT = dict(q=np.array([0.3, 1.2]), qd=np.array([0.1, -0.2]), qdd=np.array([0.5, -0.5]))
#: The reference state: near the setpoint, so that no command saturates (limits 1000 N m).
Q, QD = (0.299, 1.202), (0.08, -0.15)
BASE = load_params(CONFIG, 'computed_torque_controller')
ORIGINAL = {'controller.law': 'computed_torque', 'controller.natural_frequency': [85.0, 75.0],
            'controller.damping_ratio': [2.0, 2.0]}


def test_with_changes_merges_into_a_copy() -> None:
    merged = with_changes(BASE, {'controller.law': 'pd', 'controller.model_error.mass': 0.1})
    assert merged['controller']['law'] == 'pd' and merged['controller']['model_error']['mass'] == 0.1
    assert merged['controller']['natural_frequency'] == [85.0, 75.0]
    assert BASE['controller']['law'] == 'computed_torque' and BASE['controller']['model_error']['mass'] == 0.0


def sp_stamp(k: int) -> int:
    return SP_T0_NS + k * PERIOD_NS


def offline_command(changes: dict[str, Any]) -> np.ndarray:
    """The core law, built as at start-up from the params file with `changes`, for the reference input."""
    params = with_changes(BASE, changes)
    law = build_law(params, estimate_model(params, build_model(params)))
    return law.update(0.0, np.array(Q), np.array(QD), Setpoint(0.0, **SETPOINT))


class ControllerRig:
    def __init__(self, launcher: Launcher, node: TestNode, stats: Path) -> None:
        self.sp_pub = node.publisher(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
        self.state_pub = node.publisher(JointState, STATE_TOPIC, STATE_QOS)
        self.cmds = node.collect(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
        self.proc = launcher.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1',
                                   '-p', f'stats_file:={stats}')
        self.stats = stats
        wait_until(lambda: self.state_pub.get_subscription_count() >= 1
                   and self.sp_pub.get_subscription_count() >= 1
                   and node.node.count_publishers(COMMAND_TOPIC) >= 1, START_TIMEOUT,
                   'the controller to match the test node')
        for k in range(N_SETPOINTS):  # the controller's reader is volatile: only after our writer matched it
            self.sp_pub.publish(setpoint_msg(sp_stamp(k), JOINTS, Setpoint(sp_stamp(k) / 1e9, **SETPOINT)))
        self.params = ParamClient(node, 'computed_torque_controller')
        self.next_k = 0
        self.command(N_SETPOINTS - 1, START_TIMEOUT)  # the last setpoint is in, so all are
        self.reference = self.command()
        np.testing.assert_allclose(self.reference, offline_command({}), rtol=1e-12, atol=1e-9)
        assert np.all(np.abs(self.reference) < 900.0), self.reference

    def command(self, k: int | None = None, timeout: float = REPLY_TIMEOUT) -> np.ndarray:
        """Publish the reference state at a fresh setpoint stamp; the command that answers it."""
        if k is None:
            k, self.next_k = self.next_k, self.next_k + 1
            assert k < N_SETPOINTS - 1, 'the test ran out of setpoint stamps'
        ns = sp_stamp(k)
        msg = JointState(name=JOINTS, position=list(Q), velocity=list(QD))
        msg.header.stamp = ns_stamp(ns)
        self.state_pub.publish(msg)
        cmd = self.cmds.wait(lambda m: next((c for c in m if command_stamp(c) == ns), None), timeout,
                             f'the command for state {ns}')
        return np.array(cmd.data)


@pytest.fixture(scope='class')
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ControllerRig]:
    yield from class_rig(tmp_path_factory, 'live_ctl', ControllerRig)


@pytest.fixture
def ctl(rig: ControllerRig) -> Iterator[ControllerRig]:
    """The running controller, put back to the params file's law and gains after each test."""
    yield rig
    if rig.proc.running():
        result = rig.params.set_atomically(ORIGINAL)
        assert result.successful, result.reason


UNSTABLE = ['controller.natural_frequency/damping_ratio: unstable at 200 Hz: joint1', 'sampled limit 2',
            'allow_unstable_gains']
INVALID = {  # case -> (parameter, value, what the reason says)
    'negative_frequency': ('controller.natural_frequency', [-5.0, -5.0],
                           ['controller.natural_frequency', 'each in (0, 10000]']),
    'nan_frequency': ('controller.natural_frequency', [float('nan'), 40.0], ['controller.natural_frequency']),
    'three_values': ('controller.natural_frequency', [40.0, 40.0, 40.0],
                     ['controller.natural_frequency', 'expected 2 numbers']),
    'zero_damping': ('controller.damping_ratio', [0.0, 2.0],
                     ['controller.damping_ratio', 'each in (0, 100]']),
    'unknown_law': ('controller.law', 'nonsense_law',
                    ['controller.law', 'one of pd, ', "got 'nonsense_law'"]),
    'model_error_too_big': ('controller.model_error.mass', 1.5, ['controller.model_error.mass', '(-1, 1)']),
    # past the sampled stability limit at 200 Hz (r Kv dt < 2), though each is within its range
    'unstable_frequency': ('controller.natural_frequency', [500.0, 500.0], UNSTABLE),
    'unstable_frequency_1e4': ('controller.natural_frequency', [1.0e4, 1.0e4], UNSTABLE),
    'unstable_damping': ('controller.damping_ratio', [100.0, 100.0], UNSTABLE),
    'unstable_model_error': ('controller.model_error.mass', 0.99, ['mass ratio 1.99', 'sampled limit 2']),
    'rate_read_only': ('plant.rate_hz', 100.0, [f'plant.rate_hz: {READ_ONLY}']),
    'mass_read_only': ('robot.joint1.mass', 20.0, [f'robot.joint1.mass: {READ_ONLY}']),
    'joints_read_only': ('robot.joints', ['a', 'b'], [f'robot.joints: {READ_ONLY}']),
    'task_axes_read_only': ('trajectory.task_axes', [0, 2], [f'trajectory.task_axes: {READ_ONLY}']),
}


class TestControllerLiveParameters:
    def test_gain_change_is_in_force_at_the_next_state(self, ctl: ControllerRig) -> None:
        n_lines = len(ctl.proc.lines('parameter change accepted'))
        assert np.array_equal(ctl.command(), ctl.reference)
        result = ctl.params.set_one('controller.natural_frequency', [40.0, 40.0])
        assert result.successful, result.reason
        tau = ctl.command()
        assert not np.allclose(tau, ctl.reference), 'the new gains changed nothing'
        np.testing.assert_allclose(tau, offline_command({'controller.natural_frequency': [40.0, 40.0]}),
                                   rtol=1e-12, atol=1e-9)
        assert ctl.params.get('controller.natural_frequency') == [40.0, 40.0]
        line = ctl.proc.wait_log('parameter change accepted', REPLY_TIMEOUT, count=n_lines + 1)[n_lines]
        assert 'controller.natural_frequency [85.0, 75.0] -> [40.0, 40.0]' in line, line
        assert 'Kp [1600.0, 1600.0]' in line, line

    def test_law_change_is_in_force_at_the_next_state(self, ctl: ControllerRig) -> None:
        result = ctl.params.set_one('controller.law', 'pd')
        assert result.successful, result.reason
        tau = ctl.command()
        assert not np.allclose(tau, ctl.reference)
        np.testing.assert_allclose(tau, offline_command({'controller.law': 'pd'}), rtol=1e-12, atol=1e-9)
        assert ctl.params.get('controller.law') == 'pd'

    def test_model_error_change_is_in_force(self, ctl: ControllerRig) -> None:
        result = ctl.params.set_one('controller.model_error.mass', 0.1)
        try:
            assert result.successful, result.reason
            tau = ctl.command()
            assert not np.allclose(tau, ctl.reference)
            np.testing.assert_allclose(tau, offline_command({'controller.model_error.mass': 0.1}),
                                       rtol=1e-12, atol=1e-9)
        finally:
            assert ctl.params.set_one('controller.model_error.mass', 0.0).successful
        assert np.array_equal(ctl.command(), ctl.reference)

    def test_atomic_set_is_all_or_nothing(self, ctl: ControllerRig) -> None:
        bad = ctl.params.set_atomically({'controller.law': 'pd',
                                         'controller.natural_frequency': [-5.0, -5.0]})
        assert_refused(bad, 'controller.natural_frequency')
        assert np.array_equal(ctl.command(), ctl.reference), 'half of a refused set was applied'
        assert ctl.params.get('controller.law') == 'computed_torque'
        good = ctl.params.set_atomically({'controller.law': 'pd',
                                          'controller.natural_frequency': [40.0, 40.0]})
        assert good.successful, good.reason
        np.testing.assert_allclose(
            ctl.command(),
            offline_command({'controller.law': 'pd', 'controller.natural_frequency': [40.0, 40.0]}),
            rtol=1e-12, atol=1e-9)

    @pytest.mark.parametrize('case', list(INVALID))
    def test_invalid_set_is_refused_and_changes_nothing(self, ctl: ControllerRig, case: str) -> None:
        name, value, fragments = INVALID[case]
        before = ctl.params.get(name)
        assert_refused(ctl.params.set_one(name, value), *fragments)
        assert np.array_equal(ctl.command(), ctl.reference), 'a refused set changed the command'
        after = ctl.params.get(name)
        assert after == before, (before, after)

    def test_other_nodes_parameters_are_let_through(self, ctl: ControllerRig) -> None:
        # trajectory.duration is the trajectory publisher's (shared params file): not this node's business
        result = ctl.params.set_one('trajectory.duration', 3.0)
        assert result.successful, result.reason
        assert ctl.params.get('trajectory.duration') == 3.0
        assert np.array_equal(ctl.command(), ctl.reference)

    def test_saturations_of_a_replaced_law_still_count(self, ctl: ControllerRig) -> None:
        """Last in the class: it stops the controller to read its stats."""
        # stiff but within the sampled limit (Kv dt = 1.95 < 2, w dt = 1.95 < 4 zeta): a large
        # command on the rig's small error, not a refused set
        stiff = {'controller.natural_frequency': [390.0, 390.0], 'controller.damping_ratio': [0.5, 0.5]}
        result = ctl.params.set_atomically(stiff)
        assert result.successful, result.reason
        assert np.max(np.abs(ctl.command())) == 1000.0, 'expected a saturated command'
        assert ctl.params.set_atomically(ORIGINAL).successful
        assert np.array_equal(ctl.command(), ctl.reference)
        assert ctl.proc.stop(signal.SIGINT) == 0, ctl.proc.tail()
        stats = json.loads(ctl.stats.read_text())
        assert stats['saturations'] == 1, stats


# =============================================================================================
# sim_plant: no controller, so every lockstep step times out and takes the safe action
# =============================================================================================

def braked(msg: JointState) -> bool:
    return list(msg.velocity) == [0.0, 0.0]


def test_plant_safe_action_and_timeout_change_live(launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS)
    stats = tmp_path / 'plant.json'
    plant = launch.start('sim_plant', PLANT, '-p', 'plant.timing:=lockstep', '-p', 'plant.duration:=0.0',
                         '-p', 'wait_for_subscribers:=1', '-p', 'plant.command_timeout:=0.05',
                         '-p', 'plant.safe_action:=brake', '-p', 'case:=fast', '-p', f'stats_file:={stats}')
    states.wait_count(5, START_TIMEOUT, 'states')
    params = ParamClient(ros, 'sim_plant')
    assert all(braked(m) for m in states.msgs), 'brake: every state must have velocity exactly 0'

    t_set = time.monotonic()
    result = params.set_one('plant.safe_action', 'zero_effort')
    assert result.successful, result.reason
    n0 = len(states)
    msgs = states.wait_count(n0 + 3, REPLY_TIMEOUT, 'states after the change')
    with states.cond:
        n_before = sum(1 for t, _ in states.items if t < t_set)
    first = next((i for i, m in enumerate(msgs) if not braked(m)), None)   # the first step with zero effort
    assert first is not None, 'zero_effort: still braked after the change'
    # after the call, and by the step after the reply
    assert n_before <= first <= n0, (n_before, first, n0)
    assert all(not braked(m) for m in msgs[first:]), 'zero_effort: gravity must move the arm'
    plant.wait_log('parameter change accepted: plant.safe_action', REPLY_TIMEOUT)

    refused = {'plant.safe_action': ('explode', ['plant.safe_action', 'one of brake, zero_effort, damping']),
               'plant.damping': (-1.0, ['plant.damping', 'in [0, 1000000]']),
               'plant.command_timeout': (0.0, ['plant.command_timeout', 'in (0, 3600]']),
               'plant.max_late_periods': (101, ['plant.max_late_periods', 'an integer in [0, 100]']),
               'plant.rate_hz': (100.0, [f'plant.rate_hz: {READ_ONLY}']),
               'plant.timing': ('realtime', [f'plant.timing: {READ_ONLY}']),
               'plant.substeps': (1, [f'plant.substeps: {READ_ONLY}']),
               'robot.joint1.mass': (20.0, [f'robot.joint1.mass: {READ_ONLY}'])}
    for name, (value, fragments) in refused.items():
        before = params.get(name)
        assert_refused(params.set_one(name, value), *fragments)
        assert params.get(name) == before, name
    n1 = len(states)
    assert all(not braked(m) for m in states.wait_count(n1 + 3, REPLY_TIMEOUT, 'states')[n1 + 1:]), \
        'a refused safe action changed the behaviour'

    # the timeout is in force from the next step: 0.05 s -> 0.4 s between lockstep states
    for name, value in (('plant.max_late_periods', 5), ('plant.damping', 5.0),
                        ('plant.command_timeout', 0.4)):
        result = params.set_one(name, value)
        assert result.successful, f'{name}: {result.reason}'
        assert params.get(name) == value
    with states.cond:
        n2 = len(states.items)
    states.wait_count(n2 + 4, REPLY_TIMEOUT, 'states at the new timeout')
    with states.cond:
        gaps = np.diff([t for t, _ in states.items[n2 + 1:n2 + 4]])
    assert np.all(gaps > 0.25), gaps

    assert plant.stop(signal.SIGINT) == 0, plant.tail()
    s = json.loads(stats.read_text())
    assert s['max_late_periods'] == 5, s
    assert s['commands'] == 0 and s['safe_steps'] > 0, s


def test_a_set_mid_run_is_in_the_bag_as_a_parameter_event(tmp_path: Path) -> None:
    """The runner's recorder keeps /parameter_events: the changes of its own stack's nodes (not
    the start-up declarations, not the refused sets), so a bag says when the gains changed, and to what."""
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.serialization import deserialize_message

    from robot_control.bag import BagReader
    from robot_control.testing import Stack
    # 4 s of sim time: a starved test node sees the states late, the set must still come mid-run
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', bag=tmp_path / 'bag', hold=True,
               duration=4.0) as stack:
        # the nodes without live parameters refuse a set of what they read, rather than ignore it
        for node, name, value in (('trajectory_publisher', 'lookahead', 0.5),
                                  ('bag_recorder', 'flush_period', 1.0),
                                  ('trajectory_publisher', 'controller.law', 'pd')):
            (r,) = stack.node.set_parameters(node, {name: value})
            assert not r.successful and r.reason == f'{name}: read-only at runtime: restart the node', \
                (node, r)
        stack.release()
        stack.states.wait_count(100, 60.0, 'states before the set')
        (r,) = stack.node.set_parameters('computed_torque_controller',
                                         {'controller.damping_ratio': [1.5, 1.5]})
        assert r.successful, r.reason
        (r,) = stack.node.set_parameters('computed_torque_controller',
                                         {'controller.damping_ratio': [-1.0, 1.0]})
        assert not r.successful   # refused: no event
        stack.wait_done()
    with BagReader(tmp_path / 'bag') as reader:
        events = [(m.log_time_ns, deserialize_message(m.data, ParameterEvent))
                  for m in reader.messages('/parameter_events')]
        states = [m.log_time_ns for m in reader.messages('/joint_states')]
    assert [(e.node, [(p.name, list(p.value.double_array_value)) for p in e.changed_parameters])
            for _, e in events] == [('/computed_torque_controller',
                                     [('controller.damping_ratio', [1.5, 1.5])])]
    assert states[99] < events[0][0] < states[-1]   # recorded in the run, after the states before it

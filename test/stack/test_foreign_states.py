"""Another publisher on joint_states during a run: one state with the real stamp of the newest
state and +1 rad, one with a joint missing. The controller answers neither, the run's summary
excludes and counts both and is that of the run without them (lockstep: the offline simulation's
numbers), and the stack finishes cleanly."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from support.stack import CONFIG

from robot_control.core.simulate import simulate
from robot_control.launch import runner
from robot_control.params.config import build_law, build_model, build_trajectory, estimate_model, load_params
from robot_control.results.analysis import sim_run_data, tracking_summary
from robot_control.ros.names import STATE_QOS, STATE_TOPIC
from robot_control.testing import Stack

MASS_ERROR, COM_ERROR = 0.10, 0.05
STEPS = 401  # the fast case: 2 s at 200 Hz


def inject(stack: Stack) -> int:
    """The two foreign states, stamped as the newest state the test node got; returns the stamp."""
    pub = stack.node.publisher(JointState, STATE_TOPIC, STATE_QOS)
    stack.node.wait_matched(pub)
    stack.release()
    newest = stack.states.wait_count(100, timeout=60)[-1]
    plus = JointState(header=newest.header, name=list(newest.name),
                      position=[p + 1.0 for p in newest.position], velocity=list(newest.velocity))
    missing = JointState(header=newest.header, name=list(newest.name)[:-1],
                         position=list(newest.position)[:-1], velocity=list(newest.velocity)[:-1])
    pub.publish(plus)
    pub.publish(missing)
    return newest.header.stamp.sec * 1_000_000_000 + newest.header.stamp.nanosec


def check_run(stack: Stack, mode: str) -> object:
    codes = stack.wait_done()   # raises when a node failed or the bag was not finalised
    assert all(c in runner.CLEAN_EXITS for c in codes.values()), codes
    data = stack.run_data()
    assert data.excluded_states == {'duplicate_stamp': 1, 'malformed': 1}
    ctl, plant = stack.stats['computed_torque_controller'], stack.stats['sim_plant']
    # neither is answered: the +1 rad state is refused (a stamp taken once), the other rejected
    assert ctl['implausible_states'] == 1 and ctl['rejected_states'] == 1
    assert plant['unpaired_commands'] == 0 and plant['rejected_commands'] == 0
    counts = runner.check_counts(stack.stats, data.counts, mode)
    assert counts['all_recorded'], counts['topics']   # the bag's plant states are the plant's count
    assert int(plant['states']) == len(data.q) == data.counts['/joint_states']
    return data


def test_lockstep_run_with_foreign_states_is_the_run_without_them(tmp_path: Path) -> None:
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=MASS_ERROR,
               com_error=COM_ERROR, bag=tmp_path / 'bag', hold=True) as stack:
        inject(stack)
        data = check_run(stack, 'lockstep')
        assert stack.stats['sim_plant']['safe_steps'] == 0 and len(data.q) == STEPS
    params = load_params(CONFIG)
    model = build_model(params)
    law = build_law(params, estimate_model(params, model, mass=MASS_ERROR, com=COM_ERROR), 'computed_torque')
    offline = simulate(model, law, build_trajectory(params, model, 'fast'), 2.0, rate_hz=200.0, substeps=10)
    # lockstep equals offline: the foreign states changed nothing
    assert np.max(np.abs(offline.q - data.q)) <= 1e-9
    assert np.max(np.abs(offline.tau - data.tau)) <= 1e-9
    bag, off = tracking_summary(data), tracking_summary(sim_run_data(offline, list(model.joint_names)))
    assert bag['steps'] == off['steps'] == STEPS
    assert bag['max_joint_error'] == pytest.approx(off['max_joint_error'], rel=1e-6, abs=1e-12)
    assert bag['max_tip_error'] < 5e-4   # not the phantom 1.49 m


def test_realtime_run_with_foreign_states_finishes_cleanly(tmp_path: Path) -> None:
    with Stack(CONFIG, case='fast', mode='realtime', bag=tmp_path / 'bag', hold=True) as stack:
        inject(stack)
        data = check_run(stack, 'realtime')
        # no phantom 1 rad (1.49 m at the tip, lockstep above). Not the lecture's order: a realtime
        # run beside the suite's other workers brakes on late commands (0.017 m in Q12, 0.071 m in T3)
        assert tracking_summary(data)['max_tip_error'] < 0.3

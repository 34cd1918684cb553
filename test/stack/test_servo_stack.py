"""The five-axis servo as hardware over the stack (plant.mode servo): real nodes over DDS.

- The study (`robot-control study five_axis_servo`): plain, PD-equivalent and model-based
  reference shaping, each a lockstep run of the four nodes, equal to the offline servo plant
  at every one of the 801 steps, shaping reducing the error on joints 1-3, and its figure.
- sim_plant alone in servo mode, the test node as the controller: position references on
  position_controller/commands move the arm; bad ones (wrong length, NaN, inf, empty) are
  rejected with one line each, counted, and braked (lockstep, so every step is known).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray
from support.stack import REPO

from robot_control.params.config import build_model, build_servo, build_trajectory, load_params
from robot_control.ros.messages import command_msg, stamp_ns
from robot_control.ros.names import COMMAND_PUB_QOS, POSITION_COMMAND_TOPIC
from robot_control.studies.servo import format_servo_table, run_servo_study
from robot_control.testing import Stack

FIVE_AXIS = REPO / 'config' / 'five_axis.yaml'
STEPS = 801          # the experiment case: 4 s at 200 Hz, states 0..800
PERIOD_NS = 5_000_000


@pytest.fixture(scope='module')
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp('servo_study')
    return run_servo_study(out=out, config=FIVE_AXIS, bags=out / 'bags'), out


def test_lockstep_servo_stack_equals_offline(study: tuple[dict[str, Any], Path]) -> None:
    result, _ = study
    assert list(result['laws']) == ['servo_plain', 'servo_pd_equivalent', 'servo_model_based']
    for law, r in result['laws'].items():
        assert r['steps'] == STEPS, (law, r)
        assert r['offline_max_abs_diff_q'] == 0.0 and r['offline_max_abs_diff_reference'] == 0.0, (law, r)
        assert r['health'] == 'ok', (law, r)
        np.testing.assert_array_equal(r['max_error_deg'], r['offline_max_error_deg'])


def test_the_bag_holds_position_references(study: tuple[dict[str, Any], Path]) -> None:
    from robot_control.bag import BagReader
    result, _ = study
    with BagReader(result['laws']['servo_model_based']['bag']) as bag:
        assert ('/position_controller/commands' in bag.topics
                and '/effort_controller/commands' not in bag.topics)


def test_report_labels_a_servo_run_s_commands_as_references(study: tuple[dict[str, Any], Path]) -> None:
    """`robot-control report` on a servo bag: the command column is theta* in rad, not torque."""
    import subprocess
    import sys
    result, out = study
    bag = result['laws']['servo_model_based']['bag']
    r = subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'report', str(bag), '--config',
                        str(FIVE_AXIS),
                        '--out', str(out / 'report')], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'peak |theta*| (rad)' in r.stdout and 'peak |tau|' not in r.stdout, r.stdout
    from robot_control.results.analysis import load_run
    assert load_run(bag).command_kind == 'reference'


def test_shaping_reduces_the_error_through_the_stack(study: tuple[dict[str, Any], Path]) -> None:
    result, out = study
    err = {law: np.array(r['max_error_deg']) for law, r in result['laws'].items()}
    for j in range(3):
        assert err['servo_plain'][j] > err['servo_pd_equivalent'][j] > err['servo_model_based'][j], err
    table = format_servo_table(result)
    # the lecture's joint 1, beside ours
    assert 'lecture pd_eq' in table and '5.00' in table and '2.00' in table
    (plot,) = result['plots']
    assert Path(plot).parent == out and Path(plot).stat().st_size > 10_000


def test_servo_plant_rejects_bad_position_commands(tmp_path: Path) -> None:
    bad = {10: [1.0, 2.0, 3.0], 20: [math.nan, 0.0, 0.0, 0.0, 0.0], 30: [],
           40: [0.0, 0.0, math.inf, 0.0, 0.0]}
    params = load_params(FIVE_AXIS)
    model = build_model(params)
    q0 = build_trajectory(params, model, 'experiment').sample(0.0).q
    lift = q0 + np.radians([5.0, 5.0, 5.0, 0.0, 5.0])    # a reference away from the start: the arm moves

    def answer(state: Any) -> None:
        k = stamp_ns(state.header.stamp) // PERIOD_NS
        pub.publish(command_msg(stamp_ns(state.header.stamp), np.array(bad.get(k, lift))))

    with Stack(FIVE_AXIS, case='experiment', law='servo_plain', nodes=['sim_plant'], duration=0.25, hold=True,
               work_dir=tmp_path / 'work') as stack:
        pub = stack.node.publisher(Float64MultiArray, POSITION_COMMAND_TOPIC, COMMAND_PUB_QOS)
        stack.states.on_message = answer
        stack.node.wait_matched(pub)
        stack.release()
        stack.wait_done()
        s = stack.stats['sim_plant']
        msgs = stack.states.msgs
        lines = [ln for ln in stack.logs['sim_plant'].read_text().splitlines()
                 if 'position command rejected' in ln]
    assert s['plant_mode'] == 'servo'
    assert s['states'] == 51 and len(msgs) == 51
    assert s['rejected_commands'] == len(bad) and s['safe_steps'] == len(bad) and s['timeouts'] == 0
    assert s['commands'] == 51 - len(bad)
    assert lines and '(3 values for 5 joints)' in lines[0], lines
    assert all(len(ln) < 400 for ln in lines)
    for k in range(50):
        v_next = np.array(msgs[k + 1].velocity)
        if k in bad:   # braked over step k: held in place
            np.testing.assert_array_equal(v_next, np.zeros(5), err_msg=f'step {k}')
            np.testing.assert_array_equal(msgs[k + 1].position, msgs[k].position, err_msg=f'step {k}')
    # the servo moved the arm towards the reference, as the core's servo plant does
    from robot_control.core.plant import Plant
    plant = Plant(model, q0, substeps=10, servo=build_servo(dict(params, plant={'mode': 'servo'}), model.dof))
    for k in range(50):
        if k in bad:
            plant.qd = np.zeros(5)
        else:
            plant.step(lift, 0.005)
    np.testing.assert_array_equal(msgs[-1].position, plant.q)
    assert np.all(np.array(msgs[-1].position)[[0, 1, 2]] > q0[[0, 1, 2]] + 1e-3)

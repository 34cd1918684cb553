"""adaptive_computed_torque over DDS: lockstep equals offline, the estimate is published and
recorded (~/parameter_estimate), and controller.adaptation.freeze holds it at runtime."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray
from support.stack import CONFIG

from robot_control.bag import BagReader
from robot_control.core.simulate import simulate
from robot_control.launch.runner import RunOptions, run
from robot_control.params.config import build_law, build_model, build_trajectory, load_params
from robot_control.testing import Stack

LAW = 'adaptive_computed_torque'
ESTIMATE = '/computed_torque_controller/parameter_estimate'
STEPS = 401


def estimates(bag: Path) -> np.ndarray:
    with BagReader(bag) as reader:
        return np.array([deserialize_message(m.data, Float64MultiArray).data
                         for m in reader.messages(topics=[ESTIMATE])])


def test_adaptive_lockstep_equals_offline_and_records_its_estimate(tmp_path: Path) -> None:
    summary = run(RunOptions(config=CONFIG, law=LAW, case='fast', mode='lockstep', bag=tmp_path / 'bag',
                             mass_error=0.10, com_error=0.05))
    d = summary['offline_max_abs_diff']
    assert d['steps_compared'] == STEPS and d['q'] == 0.0 and d['tau'] == 0.0, d
    # the estimate after each command, as the offline law's after the same steps
    params = load_params(CONFIG)
    true = build_model(params)
    law = build_law(params, true.perturbed(0.10, 0.05), LAW)
    simulate(true, law, build_trajectory(params, true, 'fast'), rate_hz=200.0)
    got = estimates(tmp_path / 'bag')
    assert got.shape == (STEPS, 24)
    np.testing.assert_array_equal(got[-1], law.estimate())
    assert not np.array_equal(got[0], got[-1])   # it adapted


def test_freeze_at_runtime_holds_the_estimate(tmp_path: Path) -> None:
    with Stack(CONFIG, case='fast', law=LAW, mass_error=0.10, com_error=0.05, hold=True,
               bag=tmp_path / 'bag') as stack:
        (ok,) = stack.node.set_parameters('computed_torque_controller',
                                          {'controller.adaptation.freeze': True})
        assert ok.successful, ok.reason
        stack.release()
        stack.wait_done()
    got = estimates(tmp_path / 'bag')
    assert len(got) > 100 and np.all(got == got[0])   # frozen from the first state

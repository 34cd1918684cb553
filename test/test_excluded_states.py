"""load_run takes the plant's states only: a second state with a stamp already seen is excluded
(the first is kept), and so is one whose joint set is not the arm's; both are counted."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_control.results.analysis import excluded_text, load_run, tracking_summary

PERIOD = 5_000_000
JOINTS = ['joint1', 'joint2']
STEPS = 50


def write_bag(path: Path, inject: list[tuple[int, dict]] = ()) -> Path:
    """A stack-like bag of STEPS states, each answered; after state k of `inject`, a foreign
    JointState with the fields given (the stamp of state k unless one is given)."""
    from rosbags.typesys import Stores, get_typestore

    from robot_control.bag import BagWriter
    from robot_control.core.pairing import stamp_label
    store = get_typestore(Stores.ROS2_JAZZY)
    ty = store.types
    js, arr = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray'

    def header(ns: int):
        return ty['std_msgs/msg/Header'](
            stamp=ty['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9), frame_id='')

    def state(ns: int, name=JOINTS, position=None, velocity=None):
        k = ns // PERIOD
        q = np.array([0.1 * k * 1e-2, -0.2]) if position is None else np.asarray(position, float)
        qd = np.zeros(len(q)) if velocity is None else np.asarray(velocity, float)
        return bytes(store.serialize_cdr(ty[js](header=header(ns), name=list(name), position=q, velocity=qd,
                                                effort=np.zeros(0)), js))
    foreign = dict(inject)
    with BagWriter(path, chunk_size=1 << 16, max_chunk_age_s=None) as bag:
        for topic, type_name in (('/joint_states', js), ('/effort_controller/commands', arr),
                                 ('/computed_torque_controller/tracking_error', js)):
            bag.add_topic(topic, type_name)
        for k in range(STEPS):
            ns = k * PERIOD
            log = 1_000_000 + ns
            bag.write('/joint_states', state(ns), log)
            e, tau = np.array([1e-3, -1e-3 * k]), np.array([10.0 + k, -4.0])
            bag.write('/computed_torque_controller/tracking_error', bytes(store.serialize_cdr(
                ty[js](header=header(ns), name=JOINTS, position=e, velocity=np.zeros(2), effort=tau), js)),
                log + 100_000)
            dim = ty['std_msgs/msg/MultiArrayDimension'](label=stamp_label(ns), size=2, stride=2)
            bag.write('/effort_controller/commands', bytes(store.serialize_cdr(
                ty[arr](layout=ty['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0), data=tau),
                arr)),
                log + 200_000)
            if k in foreign:
                fields = dict(foreign[k])
                bag.write('/joint_states', state(fields.pop('stamp', ns), **fields), log + 300_000)
    return path


@pytest.fixture(scope='module')
def clean(tmp_path_factory):
    return load_run(write_bag(tmp_path_factory.mktemp('clean') / 'bag'))


def same_run(a, b) -> None:
    for key in ('t', 'q', 'qd', 'q_d', 'tau', 'state_stamp_ns', 'state_log_ns', 'command_log_ns'):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.joints == b.joints and a.counts == b.counts
    assert tracking_summary(a) == tracking_summary(b)


def test_a_clean_run_excludes_nothing(clean):
    assert clean.excluded_states == {'duplicate_stamp': 0, 'malformed': 0}
    assert clean.counts['/joint_states'] == STEPS


def test_a_second_state_with_a_seen_stamp_never_overwrites_the_first(tmp_path, clean):
    # +1 rad with the real stamp of the newest state: the first (the plant's) is kept
    run = load_run(write_bag(tmp_path / 'bag', [(20, {'position': [1.2, 0.8]})]))
    same_run(run, clean)
    assert run.excluded_states == {'duplicate_stamp': 1, 'malformed': 0}
    assert excluded_text(run.excluded_states) == '1 duplicate stamp, 0 malformed'


@pytest.mark.parametrize('fields', [
    {'name': ['joint1'], 'position': [1.0], 'velocity': [0.0]},                  # a joint missing
    {'name': ['joint1', 'joint9'], 'position': [1.0, 0.0]},                      # another joint set
    {'position': [1.0, 0.0, 3.0]},                                               # arrays not the names'
    {'name': ['joint1'], 'position': [1.0], 'velocity': [0.0], 'stamp': 20 * PERIOD + 1},  # a new stamp
])
def test_a_state_without_the_arms_joint_set_is_excluded(tmp_path, clean, fields):
    run = load_run(write_bag(tmp_path / 'bag', [(20, fields)]))
    same_run(run, clean)
    assert run.excluded_states == {'duplicate_stamp': 0, 'malformed': 1}


def test_with_the_model_its_joint_set_judges_every_state(tmp_path, clean):
    from robot_control.params.config import build_model, load_params
    config = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
    model = build_model(load_params(str(config), 'computed_torque_controller'))
    assert list(model.joint_names) == JOINTS
    bag = write_bag(tmp_path / 'bag', [(0, {'name': ['joint1'], 'position': [1.0], 'velocity': [0.0],
                                            'stamp': 1})])
    run = load_run(bag, model)
    assert run.excluded_states == {'duplicate_stamp': 0, 'malformed': 1}
    np.testing.assert_array_equal(run.q, load_run(tmp_path / 'bag', model).q)
    assert run.counts['/joint_states'] == STEPS


def test_both_kinds_in_one_run_are_counted_apart(tmp_path, clean):
    bag = write_bag(tmp_path / 'bag', [(5, {'position': [9.0, 9.0]}), (30, {'name': ['joint2']})])
    run = load_run(bag)
    same_run(run, clean)
    assert run.excluded_states == {'duplicate_stamp': 1, 'malformed': 1}


def test_report_summarizes_a_bag_with_a_joint_missing_and_says_what_it_excluded(tmp_path):
    from robot_control.studies import report
    bag = write_bag(tmp_path / 'bag', [(20, {'position': [1.2, 0.8]}), (21, {'name': ['joint1']})])
    s = report.summarize(load_run(bag), bag, 200.0)
    assert s['excluded_states'] == {'duplicate_stamp': 1, 'malformed': 1}
    assert s['tracking']['steps'] == STEPS
    assert '  excluded states: 1 duplicate stamp, 1 malformed' in report.format_run(s).splitlines()

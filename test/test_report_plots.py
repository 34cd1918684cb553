"""The report's figures on small synthetic bags: legends name the law and the case,
saturation and safe-action intervals are shaded, torque plots draw the effort limit, and a
realtime run with a 1 s start hold lines up with a lockstep run on trajectory time."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from robot_control.results.analysis import align_on_trajectory_time, intervals, load_run, saturated_rows
from robot_control.studies import plotting, report

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
PERIOD = 5_000_000
JOINTS = ['joint1', 'joint2']
STEPS = 120                      # trajectory steps of the motion
HOLD = 200                       # 1 s start hold at 200 Hz
T0 = 1_700_000_000_000_000_000   # realtime stamps are wall-clock


def desired(k: int) -> np.ndarray:
    """The path at trajectory step k (held at the start before it)."""
    tau = max(k, 0) * PERIOD / 1e9
    return np.array([0.3 + 0.5 * tau**2, -0.2 + 0.3 * tau])


def write_bag(path: Path, *, t0: int, hold: int, skip: int = 0, saturate: range = range(0),
              feed_hold: tuple[int, int] | None = None, overrides: dict | None = None) -> Path:
    """A stack-like bag: state k at t0 + k period, trajectory step k - hold; the first `skip`
    states and tracking errors missing (a recorder that joined late); commands at the
    +1000 N m limit on the trajectory steps in `saturate`; a feed hold over those steps."""
    from rosbags.typesys import Stores, get_typestore

    from robot_control.bag import BagWriter
    from robot_control.core.pairing import stamp_label
    store = get_typestore(Stores.ROS2_JAZZY)
    ty = store.types
    js, arr, jt, da = ('sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray',
                       'trajectory_msgs/msg/JointTrajectory', 'diagnostic_msgs/msg/DiagnosticArray')

    def header(ns: int):
        return ty['std_msgs/msg/Header'](
            stamp=ty['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9), frame_id='')

    def hold_msg(held: bool, since: int, until: int | None):
        kv = ty['diagnostic_msgs/msg/KeyValue']
        st = ty['diagnostic_msgs/msg/DiagnosticStatus'](
            level=1 if held else 0, name='feed_hold', message='safe action brake', hardware_id='/sim_plant',
            values=[kv(key='held', value='true' if held else 'false'), kv(key='since_ns', value=str(since)),
                    kv(key='until_ns', value='' if until is None else str(until))])
        return ty[da](header=header(until or since), status=[st])
    zero = ty['builtin_interfaces/msg/Duration'](sec=0, nanosec=0)
    with BagWriter(path, chunk_size=1 << 16, max_chunk_age_s=None) as bag:
        for topic, type_name in (('/joint_states', js), ('/effort_controller/commands', arr),
                                 ('/computed_torque_controller/tracking_error', js),
                                 ('/desired_trajectory', jt),
                                 ('/feed_hold', da)):
            bag.add_topic(topic, type_name)
        for k in range(hold + STEPS):
            ns, j = t0 + k * PERIOD, k - hold
            log = T0 + k * PERIOD
            pt = ty['trajectory_msgs/msg/JointTrajectoryPoint'](
                positions=desired(j), velocities=np.zeros(2), accelerations=np.zeros(2), effort=np.zeros(0),
                time_from_start=zero)
            bag.write('/desired_trajectory', bytes(store.serialize_cdr(
                ty[jt](header=header(ns), joint_names=JOINTS, points=[pt]), jt)), log)
            if feed_hold and j == feed_hold[0]:
                bag.write('/feed_hold', bytes(store.serialize_cdr(hold_msg(True, ns, None), da)), log)
            if feed_hold and j == feed_hold[1]:
                bag.write('/feed_hold', bytes(store.serialize_cdr(
                    hold_msg(False, t0 + (feed_hold[0] + hold) * PERIOD, ns), da)), log)
            if k < skip:
                continue
            e = np.array([1e-3, -5e-4]) * (1 + 0.01 * max(j, 0))
            q = desired(j) - e
            tau = np.array([1000.0 if j in saturate else 150.0 + j, -40.0])
            bag.write('/joint_states', bytes(store.serialize_cdr(
                ty[js](header=header(ns), name=JOINTS, position=q, velocity=np.zeros(2), effort=np.zeros(2)),
                js)),
                log + 100_000)
            bag.write('/computed_torque_controller/tracking_error', bytes(store.serialize_cdr(
                ty[js](header=header(ns), name=JOINTS, position=e, velocity=np.zeros(2), effort=tau), js)),
                log + 200_000)
            dim = ty['std_msgs/msg/MultiArrayDimension'](label=stamp_label(ns), size=2, stride=2)
            bag.write('/effort_controller/commands', bytes(store.serialize_cdr(
                ty[arr](layout=ty['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0), data=tau),
                arr)),
                log + 300_000)
    if overrides is not None:   # what the runner leaves in the bag: its overlay and the nodes' stats
        (path / 'run').mkdir()
        (path / 'run' / 'overrides.yaml').write_text(yaml.safe_dump(overrides))
        (path / 'run' / 'trajectory_publisher.json').write_text(json.dumps(
            {'setpoints': hold + STEPS, 't0_ns': t0, 'start_delay_s': hold * PERIOD / 1e9}))
    return path


def overlay(mode: str) -> dict:
    """The runner's overlay (it names the law, the error, the case and the timing; the start
    hold comes from the params file, and the trajectory publisher's stats say what it used)."""
    return {'/**': {'ros__parameters': {'case': 'fast', 'controller': {
        'law': 'computed_torque', 'model_error': {'mass': 0.10, 'com': 0.05}}}},
        '/**/sim_plant': {'ros__parameters': {'plant': {'timing': mode, 'duration': 2.0}}}}


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp('bags')
    lock = write_bag(root / 'bag_20261216_a', t0=0, hold=0, overrides=overlay('lockstep'))
    rt = write_bag(root / 'bag_20261216_b', t0=T0, hold=HOLD, skip=3, saturate=range(40, 50),
                   feed_hold=(80, 90), overrides=overlay('realtime'))
    return lock, rt


def test_realtime_with_a_start_hold_aligns_with_lockstep_on_trajectory_time(bags):
    lock, rt = (load_run(b) for b in bags)
    # as recorded, the two are shifted by the hold less the 3 states the recorder missed
    assert rt.t[HOLD - 3] == pytest.approx(HOLD * PERIOD / 1e9 - 3 * PERIOD / 1e9)
    align_on_trajectory_time(lock, 0.0)
    align_on_trajectory_time(rt, 1.0)
    moving = rt.t >= 0
    np.testing.assert_allclose(rt.t[moving], lock.t, atol=1e-12)
    np.testing.assert_allclose(rt.q_d[moving], lock.q_d, atol=1e-12)
    assert rt.t[0] == pytest.approx(-1.0 + 3 * PERIOD / 1e9) and rt.time_axis == 'trajectory'
    # the feed hold, on the same axis
    assert rt.safe_intervals == [pytest.approx((80 * PERIOD / 1e9, 90 * PERIOD / 1e9))]


def test_saturated_rows_and_intervals(bags):
    rt = align_on_trajectory_time(load_run(bags[1]), 1.0)
    sat = saturated_rows(rt.tau, np.array([1000.0, 1000.0]))
    assert sat.sum() == 10
    assert intervals(rt.t, sat, 0.005) == [pytest.approx((0.2, 0.25))]
    assert not saturated_rows(rt.tau, None).any()


@pytest.fixture(scope='module')
def reported(bags, tmp_path_factory):
    """`robot-control report` on both bags, every figure kept open for inspection."""
    out = tmp_path_factory.mktemp('report')
    # a params file whose start hold (1 s) is the realtime run's, not the lockstep one's
    config = out / 'lecture_2r_hold.yaml'
    config.write_text(CONFIG.read_text()
                      + '/**/trajectory_publisher:\n  ros__parameters:\n    start_delay: 1.0\n')
    figures: dict[str, object] = {}
    finish = plotting._finish

    def keep(fig, path):
        figures[Path(path).stem] = fig
        fig.savefig(path, dpi=40)
        return Path(path)
    plotting._finish = keep
    try:
        rc = report.main(argparse.Namespace(bags=[str(b) for b in bags], out=str(out), config=str(config),
                                            log=False, json=False))
    finally:
        plotting._finish = finish
    assert rc == 0
    return figures, json.loads((out / 'report.json').read_text())


LOCK = 'computed torque (10%/5% model error), fast case, lockstep'
RT = 'computed torque (10%/5% model error), fast case, realtime'


def legend_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_legends_name_law_and_case_not_the_bag_folder(reported):
    figures, data = reported
    assert [r['label'] for r in data['runs']] == [LOCK, RT]
    for name in ('joint_errors', 'tip_errors', 'torques', 'joint_angles'):
        texts = ' | '.join(legend_texts(figures[name].axes[0]))
        assert LOCK in texts and RT in texts and 'bag_20261216' not in texts, (name, texts)
    assert data['runs'][1]['run'] == {'law': 'computed_torque', 'case': 'fast', 'mode': 'realtime',
                                      'model_error': {'mass': 0.10, 'com': 0.05}, 'start_delay': 1.0}
    assert data['runs'][0]['run']['start_delay'] == 0.0   # the stats' hold, not the params file's


def test_the_report_draws_both_runs_on_one_trajectory_time_axis(reported):
    figures, _ = reported
    lines = {line.get_label(): line for line in figures['torques'].axes[0].get_lines()}
    lock, rt = lines[LOCK].get_xdata(), lines[RT].get_xdata()
    assert lock[0] == 0.0 and rt[0] == pytest.approx(-1.0 + 3 * PERIOD / 1e9)
    np.testing.assert_allclose(rt[rt >= 0], lock, atol=1e-12)


def spans(ax, label: str) -> list[tuple[float, float]]:
    """The x extent of the shaded spans (axvspan rectangles) with that legend label."""
    return [(float(p.get_x()),
             float(p.get_x() + p.get_width())) for p in ax.patches if p.get_label() == label]


def test_saturation_and_safe_action_are_shaded_on_error_and_torque_plots(reported):
    figures, data = reported
    for name in ('joint_errors', 'tip_errors', 'torques'):
        ax = figures[name].axes[0]
        assert spans(ax, f'{RT}: saturated') == [pytest.approx((0.2, 0.25))], name
        assert spans(ax, f'{RT}: safe action') == [pytest.approx((0.4, 0.45))], name
        assert not spans(ax, f'{LOCK}: saturated')
        texts = legend_texts(ax)
        assert f'{RT}: saturated' in texts and f'{RT}: safe action' in texts
        assert len(figures[name].axes[-1].patches) >= 2   # every subplot is shaded, not only the first
    assert data['runs'][1]['saturated_steps'] == 10 and data['runs'][0]['saturated_steps'] == 0
    assert data['runs'][1]['safe_intervals_s'] == [pytest.approx([0.4, 0.45])]


def test_torque_plots_draw_the_effort_limit(reported):
    figures, _ = reported
    for j, ax in enumerate(figures['torques'].axes):
        levels = sorted(float(line.get_ydata()[0]) for line in ax.get_lines() if line.get_linestyle() == '--')
        assert levels == [-1000.0, 1000.0], j
    assert 'effort limit' in legend_texts(figures['torques'].axes[0])
    assert figures['torques'].axes[-1].get_xlabel() == 'trajectory time (s)'


def test_a_bag_without_the_runner_overlay_keeps_its_folder_name(tmp_path):
    bag = write_bag(tmp_path / 'plain_bag', t0=0, hold=0)
    info = report.run_info(bag, {'controller': {'law': 'pd'}})
    assert info['law'] is None and report.run_label(info, 'plain_bag') == 'plain_bag'

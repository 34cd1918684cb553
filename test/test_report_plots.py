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
              feed_hold: tuple[int, int] | None = None, overrides: dict | None = None,
              switch: tuple[int, int] | None = None) -> Path:
    """A stack-like bag: state k at t0 + k period, trajectory step k - hold; the first `skip`
    states and tracking errors missing (a recorder that joined late); commands at the
    +1000 N m limit on the trajectory steps in `saturate`; a feed hold over those steps;
    `switch`: a second controller (pd_controller) answers the trajectory steps in that range."""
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
        second = (('/pd_controller/tracking_error', js),) if switch else ()
        for topic, type_name in (('/joint_states', js), ('/effort_controller/commands', arr),
                                 ('/computed_torque_controller/tracking_error', js),
                                 ('/desired_trajectory', jt),
                                 ('/feed_hold', da)) + second:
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
            other = switch is not None and switch[0] <= j < switch[1]
            ctl = 'pd_controller' if other else 'computed_torque_controller'
            bag.write(f'/{ctl}/tracking_error', bytes(store.serialize_cdr(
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


def test_the_title_names_each_run_on_a_line_of_its_own(reported):
    figures, _ = reported
    for name in ('joint_errors', 'tip_errors', 'torques', 'joint_angles'):
        lines = figures[name]._suptitle.get_text().split('\n')
        assert LOCK in lines and RT in lines, (name, lines)   # whole, each on its own line
        assert not any(LOCK in ln and RT in ln for ln in lines)


def test_saturated_steps_have_a_rug_of_ticks_on_every_axis(reported):
    figures, _ = reported
    for name in ('joint_errors', 'tip_errors', 'torques'):
        for ax in figures[name].axes:
            rugs = [line for line in ax.get_lines() if line.get_gid() == 'saturation_rug']
            assert len(rugs) == 1 and rugs[0].get_marker() == '|', name
            np.testing.assert_allclose(rugs[0].get_xdata(), 0.2 + PERIOD / 1e9 * np.arange(10), atol=1e-12)


def test_legends_are_legible_at_the_saved_size(reported):
    figures, _ = reported
    for name, fig in figures.items():
        for ax in fig.axes:
            if ax.get_legend() is not None:
                assert min(t.get_fontsize() for t in ax.get_legend().get_texts()) >= 9, name


def test_runs_of_very_different_length_get_a_note_on_the_time_axis(tmp_path):
    from robot_control.results.analysis import RunData

    def run(seconds: float, label: str) -> RunData:
        t = np.arange(0.0, seconds, 0.005)
        z = np.zeros((len(t), 2))
        return RunData(t, z, z, z, z, JOINTS, label=label)
    short, long = run(2.0, 'fast'), run(60.0, 'slow')
    figures = {}
    finish = plotting._finish
    plotting._finish = lambda fig, path: figures.setdefault(Path(path).stem, fig) and Path(path)
    try:
        plotting.plot_joint_errors([short, long], tmp_path, title='fast\nslow')
        plotting.plot_joint_errors([short, run(3.0, 'fast2')], tmp_path, name='alike', title='a\nb')
    finally:
        plotting._finish = finish
    label = figures['joint_errors'].axes[-1].get_xlabel()
    assert 'note: the runs last' in label and 'to 60 s' in label, label
    assert figures['alike'].axes[-1].get_xlabel() == 't (s)'


def test_a_switched_run_draws_each_controller_in_its_phase_and_marks_the_handovers(tmp_path):
    """A bag whose pd_controller answered steps 40-79: every step is a row, labelled with its
    controller; the figures draw three phases, two handovers, and the text says so."""
    bag = write_bag(tmp_path / 'switched', t0=0, hold=0, switch=(40, 80))
    run = load_run(bag)
    assert len(run.t) == STEPS and run.controllers == ['computed_torque_controller', 'pd_controller']
    assert run.row_controller.tolist() == [0] * 40 + [1] * 40 + [0] * (STEPS - 80)
    phases = report.controller_phases(run)
    assert [(p['controller'], p['steps']) for p in phases] == [
        ('computed_torque_controller', 40), ('pd_controller', 40), ('computed_torque_controller', 40)]
    assert phases[1]['from_s'] == pytest.approx(0.2) and phases[1]['to_s'] == pytest.approx(0.395)
    text = report.format_run(report.summarize(run, bag, 200.0))
    assert 'controllers: computed_torque_controller 0.000-0.195 s (40 steps), then pd_controller' in text
    figures = {}
    finish = plotting._finish
    plotting._finish = lambda fig, path: figures.setdefault(Path(path).stem, fig) and Path(path)
    try:
        plotting.plot_runs([run], tmp_path / 'out', title='switched')
    finally:
        plotting._finish = finish
    for name in ('joint_errors', 'torques'):
        ax = figures[name].axes[0]
        texts = legend_texts(ax)
        assert 'switched: computed_torque_controller' in texts and 'switched: pd_controller' in texts, texts
        assert 'switched: handover' in texts
        handovers = [line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() not in ('-', '-.')
                     and len(line.get_xdata()) == 2 and line.get_xdata()[0] == line.get_xdata()[1]]
        assert handovers == pytest.approx([0.2, 0.4]), handovers
        pd = next(line for line in ax.get_lines() if line.get_label() == 'switched: pd_controller')
        y = np.asarray(pd.get_ydata(), float)
        assert np.isfinite(y[40:80]).all() and np.isnan(y[:40]).all() and np.isnan(y[80:]).all()


def test_the_error_comparison_draws_degrees_when_asked(tmp_path):
    """The servo study's figure is in degrees, as its table."""
    from robot_control.results.analysis import RunData
    t = np.arange(0.0, 1.0, 0.005)
    e = np.full((len(t), 2), 0.01)
    run = RunData(t, np.zeros_like(e), np.zeros_like(e), e, np.zeros_like(e), JOINTS, label='servo')
    figures = {}
    finish = plotting._finish
    plotting._finish = lambda fig, path: figures.setdefault(Path(path).stem, fig) and Path(path)
    try:
        plotting.plot_error_comparison([run], tmp_path, log=False, degrees=True, name='deg')
        plotting.plot_error_comparison([run], tmp_path, log=False, name='rad')
    finally:
        plotting._finish = finish
    ax = figures['deg'].axes[0]
    assert ax.get_ylabel() == 'e joint1 (deg)' and figures['rad'].axes[0].get_ylabel() == 'e joint1 (rad)'
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), np.degrees(0.01))


def test_overlapping_robustness_bands_each_keep_a_hatch_of_their_own(tmp_path):
    levels = [0.0, 0.1, 0.2]
    per = {f'{u:g}': {'median': 1e-4 * (1 + u), 'worst': 1e-3 * (1 + u)} for u in levels}
    result = {'levels': levels, 'laws': {'computed_torque': per, 'feedforward': per}, 'case': 'fast',
              'runs_per_level': 5, 'rate_hz': 200.0}
    figures = {}
    finish = plotting._finish
    plotting._finish = lambda fig, path: figures.setdefault(Path(path).stem, fig) and Path(path)
    try:
        plotting.plot_robustness(result, tmp_path)
    finally:
        plotting._finish = finish
    bands = [c for c in figures['robustness'].axes[0].collections if 'median to worst' in c.get_label()]
    assert len(bands) == 2 and len({b.get_hatch() for b in bands}) == 2   # the same band twice: both show
    assert all(b.get_facecolor()[0][3] <= 0.15 for b in bands)

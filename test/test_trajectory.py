"""Desired trajectories: derivatives, the lecture's tip path, holding, IK branches, DLS IK."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from robot_control.core.model import RobotModel
from robot_control.core.trajectory import (
    CartesianViaPoints,
    DampedLeastSquaresIK,
    JointViaPoints,
    PlanarTwoLinkIK,
    cubic,
    quintic,
)
from robot_control.core.validation import ConfigError
from robot_control.params.config import build_model, build_trajectory, load_model, load_params

LECTURE_YAML = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
H = 1e-5
SCALINGS = {'cubic': cubic, 'quintic': quintic}


@pytest.fixture(scope='module')
def params() -> dict:
    return load_params(LECTURE_YAML)


@pytest.fixture(scope='module')
def model(params) -> RobotModel:
    return build_model(params)


@pytest.fixture(scope='module')
def fast(params, model):
    return build_trajectory(params, model, 'fast')


def lecture_y(t: float, T: float = 2.0) -> float:
    """The lecture's tip height: cubic 0.55 -> 1.45 in T/2, then back, written out here."""
    half = T / 2
    u = min(max(t, 0.0), T)
    if u <= half:
        s = u / half
        return 0.55 + 0.9 * (3 * s**2 - 2 * s**3)
    s = (u - half) / half
    return 1.45 - 0.9 * (3 * s**2 - 2 * s**3)


def assert_fd_consistent(traj, times, tol_qd=1e-7, tol_qdd=1e-6) -> None:
    for t in times:
        sp, a, b = traj.sample(t), traj.sample(t - H), traj.sample(t + H)
        np.testing.assert_allclose(sp.qd, (b.q - a.q) / (2 * H), rtol=0,
                                   atol=tol_qd * max(1, np.abs(sp.qd).max()))
        np.testing.assert_allclose(sp.qdd, (b.qd - a.qd) / (2 * H), rtol=0,
                                   atol=tol_qdd * max(1, np.abs(sp.qdd).max()))


# interior times, away from the segment joints (qdd of a cubic jumps at t = 0 and t = T)
FAST_TIMES = [0.05, 0.23, 0.5, 0.81, 0.99, 1.01, 1.37, 1.66, 1.95]


def test_scalings_are_consistent():
    for sc in SCALINGS.values():
        assert sc.s(0.0)[:2] == (0.0, 0.0) and sc.s(1.0)[0] == pytest.approx(1.0) and sc.s(1.0)[1] == 0.0
        for u in (0.1, 0.4, 0.75):
            np.testing.assert_allclose(sc.s(u)[1], (sc.s(u + H)[0] - sc.s(u - H)[0]) / (2 * H), atol=1e-8)
            np.testing.assert_allclose(sc.s(u)[2], (sc.s(u + H)[1] - sc.s(u - H)[1]) / (2 * H), atol=1e-8)
    assert quintic.s(0.0)[2] == 0.0 and quintic.s(1.0)[2] == pytest.approx(0.0, abs=1e-12)


def test_lecture_cartesian_derivatives_match_finite_differences(fast):
    assert fast.duration == 2.0
    assert_fd_consistent(fast, FAST_TIMES)


@pytest.mark.parametrize('scaling', sorted(SCALINGS))
def test_joint_via_points_derivatives_and_stops(scaling):
    pts = [[0.0, 0.0, -1.5], [0.5, 0.7, -1.0], [-0.2, 0.1, -1.2]]
    traj = JointViaPoints(pts, [1.0, 1.5], SCALINGS[scaling])
    assert traj.dof == 3 and traj.duration == 2.5
    assert_fd_consistent(traj, [0.1, 0.5, 0.93, 1.07, 1.8, 2.4])
    for t, p in ((0.0, pts[0]), (1.0, pts[1]), (2.5, pts[2])):
        sp = traj.sample(t)
        np.testing.assert_allclose(sp.q, p, atol=1e-15)
        np.testing.assert_allclose(sp.qd, 0.0, atol=1e-15)        # stops at each via point
        if scaling == 'quintic':
            np.testing.assert_allclose(sp.qdd, 0.0, atol=1e-12)
    # midway through segment 1, half the way (both scalings are symmetric)
    np.testing.assert_allclose(traj.sample(0.5).q, np.mean(pts[:2], axis=0), atol=1e-15)


def test_tip_follows_the_lecture_path(model, fast):
    for t in np.linspace(0.0, 2.0, 81):
        sp = fast.sample(t)
        x = model.tip_position(sp.q)
        np.testing.assert_allclose(x, [0.0, lecture_y(t), 0.0], rtol=0, atol=1e-9)
        # and the tip velocity is the path's derivative
        ydot = (lecture_y(t + H) - lecture_y(t - H)) / (2 * H) if 0 < t < 2.0 else 0.0
        np.testing.assert_allclose(model.jacobian(sp.q)[:2] @ sp.qd, [0.0, ydot], rtol=0, atol=1e-7)
    xd, xdd = fast.cartesian(0.5)[1:]
    assert xd[0] == 0.0 and xd[1] > 0.5 and xdd[0] == 0.0


def test_holds_the_final_point_past_the_end(model, fast):
    end = fast.sample(fast.duration)
    for t in (2.0, 2.005, 3.0, 100.0):
        sp = fast.sample(t)
        np.testing.assert_allclose(sp.q, end.q, atol=0)
        assert not np.any(sp.qd) and not np.any(sp.qdd)
    np.testing.assert_allclose(model.tip_position(end.q), [0.0, 0.55, 0.0], atol=1e-12)
    # it is where it started (there and back), approached smoothly
    np.testing.assert_allclose(end.q, fast.sample(0.0).q, atol=1e-12)
    np.testing.assert_allclose(fast.sample(2.0 - 1e-6).qd, 0.0, atol=1e-4)
    joint = JointViaPoints([[0.0, 1.0], [1.0, 2.0]], [1.0], quintic)
    for t in (1.0, 1.5, 10.0):
        sp = joint.sample(t)
        assert sp.q.tolist() == [1.0, 2.0] and not np.any(sp.qd) and not np.any(sp.qdd)


def test_elbow_branch_mirrors_q_but_keeps_the_tip_path(params, model, fast):
    other = copy.deepcopy(params)
    other['trajectory']['elbow'] = -1
    mirror = build_trajectory(other, model, 'fast')
    for t in (0.0, 0.3, 0.77, 1.0, 1.5, 2.0):
        a, b = fast.sample(t), mirror.sample(t)
        assert a.q[1] > 0.1 and b.q[1] < -0.1                      # different branches
        # mirror image about the line to the target, which is the +Y axis: q1' = pi - q1, q2' = -q2
        np.testing.assert_allclose(b.q, [np.pi - a.q[0], -a.q[1]], atol=1e-12)
        np.testing.assert_allclose(b.qd, [-a.qd[0], -a.qd[1]], atol=1e-9)
        np.testing.assert_allclose(model.tip_position(b.q), model.tip_position(a.q), atol=1e-12)
    assert_fd_consistent(mirror, FAST_TIMES)


def test_planar_ik_checks():
    with pytest.raises(ConfigError, match='trajectory.elbow'):
        PlanarTwoLinkIK(1.0, 1.0, elbow=0)
    with pytest.raises(ValueError, match='out of reach'):
        PlanarTwoLinkIK(1.0, 1.0).solve(np.array([0.0, 2.1]))


def test_bad_segments_raise():
    with pytest.raises(ConfigError, match='durations'):
        JointViaPoints([[0.0], [1.0]], [0.0])
    with pytest.raises(ConfigError, match='two points'):
        JointViaPoints([[0.0]], [])
    with pytest.raises(ValueError, match='^t:'):
        JointViaPoints([[0.0], [1.0]], [1.0]).sample(np.nan)


# -- damped least squares on a redundant arm -------------------------------------------------
PANDA = {'urdf': 'example-robot-data:panda_description/urdf/panda.urdf',
         'joints': [f'panda_joint{i}' for i in range(1, 8)], 'tip_frame': 'panda_hand'}
PANDA_SEED = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8])
LINE = np.array([0.05, -0.05, 0.08])   # m, a short straight line in 1 s


@pytest.fixture(scope='module')
def panda_line():
    panda = load_model(PANDA)
    x0 = panda.tip_position(PANDA_SEED)
    ik = DampedLeastSquaresIK(panda, [0, 1, 2], PANDA_SEED)
    return panda, x0, CartesianViaPoints(panda, [x0, x0 + LINE], [1.0], ik, [0, 1, 2], cubic)


def test_dls_ik_follows_a_cartesian_line_on_the_panda(panda_line):
    panda, x0, traj = panda_line
    assert traj.dof == 7
    for t in np.linspace(0.0, 1.2, 25):
        sp = traj.sample(t)
        s, sd, sdd = cubic.s(min(t, 1.0))
        if t >= 1.0:
            sd = sdd = 0.0
        np.testing.assert_allclose(panda.tip_position(sp.q), x0 + LINE * s, rtol=0, atol=1e-9)
        J = panda.jacobian(sp.q)[:3]
        np.testing.assert_allclose(J @ sp.qd, LINE * sd, rtol=0, atol=1e-9)
        np.testing.assert_allclose(J @ sp.qdd + panda.jacobian_dot_qd(sp.q, sp.qd)[:3], LINE * sdd, rtol=0,
                                   atol=1e-8)
    np.testing.assert_allclose(traj.sample(0.0).q, PANDA_SEED, atol=1e-12)   # starts at the seed


def test_dls_joint_trajectory_is_self_consistent(panda_line):
    _, _, traj = panda_line
    assert_fd_consistent(traj, [0.1, 0.3, 0.5, 0.77, 0.95], tol_qd=1e-5, tol_qdd=1e-4)


# --- TrajectoryClock: start hold, feed hold and smooth resume ----------------------------------

def _line() -> JointViaPoints:
    from robot_control.core.trajectory import JointViaPoints
    return JointViaPoints([[0.0, 0.0], [1.0, -2.0]], [2.0])


def test_clock_without_holds_is_the_stamp_offset_exactly() -> None:
    from robot_control.core.simulate import step_time
    from robot_control.core.trajectory import TrajectoryClock
    clock = TrajectoryClock(7_000_000_000)
    traj = _line()
    for k in range(0, 400, 37):
        sp = clock.sample(traj, 7_000_000_000 + k * 5_000_000)
        ref = traj.sample(step_time(k, 5_000_000))
        assert sp.t == ref.t
        np.testing.assert_array_equal(sp.qdd, ref.qdd)  # bit for bit: lockstep stays equal to offline


def test_start_delay_holds_the_start_at_rest() -> None:
    from robot_control.core.trajectory import TrajectoryClock
    clock = TrajectoryClock(0, start_delay_ns=1_000_000_000)
    traj = _line()
    for s in (0, 500_000_000, 999_999_999):
        sp = clock.sample(traj, s)
        np.testing.assert_array_equal(sp.q, [0.0, 0.0])
        assert not np.any(sp.qd) and not np.any(sp.qdd), 'a held setpoint carries velocity or acceleration'
    assert clock.at(1_500_000_000)[0] == pytest.approx(0.5)


def test_feed_hold_stands_still_and_resumes_smoothly_from_where_it_stopped() -> None:
    from robot_control.core.trajectory import TrajectoryClock
    clock = TrajectoryClock(0, ramp=0.5)
    traj = _line()
    clock.hold(800_000_000)
    tau_h = clock.at(800_000_000)[0]
    assert tau_h == pytest.approx(0.8)
    held = clock.sample(traj, 1_500_000_000)
    np.testing.assert_allclose(held.q, traj.sample(0.8).q)
    assert not np.any(held.qd) and not np.any(held.qdd)
    clock.resume(2_000_000_000)
    # continuous in tau and in rate; rate reaches 1 at the end of the ramp
    ts = np.arange(1_990_000_000, 2_600_000_000, 1_000_000)
    taus = np.array([clock.at(int(s))[0] for s in ts])
    rates = np.array([clock.at(int(s))[1] for s in ts])
    assert np.all(np.diff(taus) >= 0) and np.max(np.abs(np.diff(taus))) < 1.01e-3
    assert np.max(np.abs(np.diff(rates))) < 0.01, 'the rate jumps: the reference velocity would step'
    assert clock.at(2_500_000_000)[1] == 1.0
    assert clock.at(2_500_000_000)[0] == pytest.approx(0.8 + 0.25)
    # qd along the ramp = q'(tau) * rate: starts at zero, no step
    assert np.all(clock.sample(traj, 2_000_000_000).qd == 0.0)
    mid = clock.sample(traj, 2_250_000_000)
    tau, r, rd = clock.at(2_250_000_000)
    ref = traj.sample(tau)
    np.testing.assert_allclose(mid.qd, ref.qd * r)
    np.testing.assert_allclose(mid.qdd, ref.qdd * r * r + ref.qd * rd)


def test_a_hold_before_earlier_pieces_truncates_them() -> None:
    from robot_control.core.trajectory import TrajectoryClock
    clock = TrajectoryClock(0)
    clock.hold(1_000_000_000)
    clock.resume(2_000_000_000)
    clock.hold(1_500_000_000)   # a late-reported hold inside an earlier hold: still held at tau 1.0
    assert clock.held and clock.at(3_000_000_000)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        TrajectoryClock(0, ramp=0.0)


def test_trajectory_clock_forgets_pieces_older_than_a_minute() -> None:
    """A node that runs for days: two pieces per feed hold would grow without bound."""
    from robot_control.core.trajectory import TrajectoryClock
    c = TrajectoryClock(0)
    s = 10**9
    for i in range(1000):           # a hold and a resume every 10 s for about 3 hours
        c.hold(i * 10 * s)
        c.resume(i * 10 * s + s)
    assert len(c.pieces) <= 14
    tau, rate, _ = c.at(999 * 10 * s + 2 * s)
    assert tau > 0 and 0 < rate <= 1  # still on the ramp after the newest resume, time moving on

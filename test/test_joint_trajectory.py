"""JointSpline and Plan against closed-form values
(JTC's interpolation, robot_control/core/joint_trajectory.py)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from robot_control.core import joint_trajectory
from robot_control.core.joint_trajectory import (
    JointGoal,
    JointSpline,
    Plan,
    Waypoint,
    check_limits,
    pchip_velocities,
)
from robot_control.core.trajectory import JointViaPoints, Setpoint, TrajectoryClock, quintic
from robot_control.params.config import build_model, load_params

LECTURE = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'

A = np.array


def rest(q) -> Setpoint:
    q = A(q, float)
    return Setpoint(0.0, q, np.zeros_like(q), np.zeros_like(q))


def goal(points, joints=(0, 1), dof=2) -> JointGoal:
    return JointGoal.checked(joints, dof, points)


def test_quintic_rest_to_rest_is_the_quintic_time_scaling() -> None:
    q0, q1, T = A([0.1, -0.4]), A([1.3, 0.2]), 1.7
    sp = JointSpline(rest(q0), goal([Waypoint(T, q1, np.zeros(2), np.zeros(2))]))
    assert sp.kinds == ['quintic']
    for t in np.linspace(0, T, 23):
        s, sd, sdd = quintic.s(t / T)
        got = sp.sample(t)
        np.testing.assert_allclose(got.q, q0 + (q1 - q0) * s, atol=1e-12)
        np.testing.assert_allclose(got.qd, (q1 - q0) * sd / T, atol=1e-12)
        np.testing.assert_allclose(got.qdd, (q1 - q0) * sdd / T**2, atol=1e-11)


def test_cubic_where_only_velocities_closed_form() -> None:
    # p(t) = t + c2 t^2 + c3 t^3 with p(2) = 2, p'(2) = 0: by hand, c2 = 1/2, c3 = -1/4
    p0, v0, p1, v1, T = 0.0, 1.0, 2.0, 0.0, 2.0
    c2, c3 = 0.5, -0.25
    start = Setpoint(0.0, A([p0]), A([v0]), A([0.0]))
    sp = JointSpline(start, goal([Waypoint(T, A([p1]), A([v1]))], joints=(0,), dof=1))
    assert sp.kinds == ['cubic']
    for t in (0.0, 0.3, 1.0, 1.9):
        got = sp.sample(t)
        assert got.q[0] == pytest.approx(p0 + v0 * t + c2 * t**2 + c3 * t**3, abs=1e-12)
        assert got.qd[0] == pytest.approx(v0 + 2 * c2 * t + 3 * c3 * t**2, abs=1e-12)
        assert got.qdd[0] == pytest.approx(2 * c2 + 6 * c3 * t, abs=1e-12)
    assert sp.sample(T - 1e-9).q[0] == pytest.approx(p1, abs=1e-8)


def test_positions_only_is_cubic_with_pchip_velocities() -> None:
    # not JTC's linear segments (their velocity steps at every point): velocities at the knots by
    # the monotone rule, 0 where the secants change sign (both joints here), 0 at the end
    sp = JointSpline(rest([0.0, 1.0]), goal([Waypoint(0.5, A([1.0, 0.0])), Waypoint(1.5, A([1.0, 2.0]))]))
    assert sp.kinds == ['cubic', 'cubic']
    np.testing.assert_allclose(sp.sample(0.5).q, [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(sp.sample(0.5).qd, [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(sp.sample(0.25).q, [0.5, 0.5], atol=1e-12)   # a symmetric cubic's midpoint
    np.testing.assert_allclose(sp.sample(0.25).qd, [3.0, -3.0], atol=1e-12)  # 1.5 x the secant slope
    np.testing.assert_allclose(sp.sample(1.5 - 1e-9).qd, [0.0, 0.0], atol=1e-7)


def test_endpoints_and_knots_match_the_given_values() -> None:
    pts = [Waypoint(0.4, A([0.5, 0.1]), A([0.8, -0.3]), A([1.0, 2.0])),
           Waypoint(1.0, A([1.0, -0.2]), A([0.2, 0.1]), A([-3.0, 0.5])),
           Waypoint(1.8, A([0.7, 0.4]), A([0.0, 0.0]), A([0.0, 0.0]))]
    start = Setpoint(0.0, A([0.2, 0.3]), A([0.1, 0.0]), A([0.0, -1.0]))
    sp = JointSpline(start, goal(pts))
    assert sp.kinds == ['quintic'] * 3
    h = 1e-7
    got0 = sp.sample(0.0)
    np.testing.assert_allclose(got0.q, start.q, atol=1e-15)
    np.testing.assert_allclose(got0.qd, start.qd, atol=1e-15)
    np.testing.assert_allclose(got0.qdd, start.qdd, atol=1e-15)
    for p in pts[:-1]:
        after, before = sp.sample(p.t), sp.sample(p.t - h)
        np.testing.assert_allclose(after.q, p.q, atol=1e-12)
        np.testing.assert_allclose(after.qd, p.qd, atol=1e-11)
        np.testing.assert_allclose(after.qdd, p.qdd, atol=1e-9)
        # continuity at the knot: the segment before ends where the next starts
        np.testing.assert_allclose(before.q, after.q, atol=1e-6)
        np.testing.assert_allclose(before.qd, after.qd, atol=1e-5)
        np.testing.assert_allclose(before.qdd, after.qdd, atol=1e-4)
    end = sp.sample(pts[-1].t - 1e-9)
    np.testing.assert_allclose(end.q, pts[-1].q, atol=1e-8)
    np.testing.assert_allclose(end.qd, 0.0, atol=1e-7)
    np.testing.assert_allclose(end.qdd, 0.0, atol=1e-5)
    past = sp.sample(5.0)   # held at rest past the end
    np.testing.assert_array_equal(past.q, pts[-1].q)
    np.testing.assert_array_equal(past.qd, [0.0, 0.0])


def test_mixed_fields_pick_the_kind_per_segment_as_jtc() -> None:
    pts = [Waypoint(0.5, A([1.0]), A([0.5]), A([0.0])),   # start has all: quintic
           Waypoint(1.0, A([1.2]), A([0.0])),                # velocities only on one end: cubic
           Waypoint(1.5, A([1.4]))]                          # positions only: linear
    sp = JointSpline(Setpoint(0.0, A([0.0]), A([0.0]), A([0.0])), goal(pts, joints=(0,), dof=1))
    # some point gives velocities: the goal is taken as given, JTC's kinds (no PCHIP velocities)
    assert sp.kinds == ['quintic', 'cubic', 'linear']


def test_partial_goal_holds_the_other_joints_at_the_start_position() -> None:
    start = rest([0.3, -0.7, 1.1])
    sp = JointSpline(start, goal([Waypoint(1.0, A([2.0]))], joints=(1,), dof=3))
    for t in (0.0, 0.5, 1.0, 3.0):
        got = sp.sample(t)
        assert got.q[0] == 0.3 and got.q[2] == 1.1 and got.qd[0] == 0.0
    assert sp.sample(0.5).q[1] == pytest.approx(0.65)


def test_goal_in_another_joint_order() -> None:
    start = rest([0.0, 0.0])
    a = JointSpline(start, goal([Waypoint(1.0, A([1.0, 2.0]))], joints=(0, 1)))
    b = JointSpline(start, goal([Waypoint(1.0, A([2.0, 1.0]))], joints=(1, 0)))
    np.testing.assert_array_equal(a.sample(0.3).q, b.sample(0.3).q)


def test_first_point_at_time_zero_skips_the_start_state() -> None:
    sp = JointSpline(rest([0.0]),
                     goal([Waypoint(0.0, A([1.0])), Waypoint(1.0, A([2.0]))], joints=(0,), dof=1))
    assert sp.sample(0.0).q[0] == 1.0 and sp.kinds == ['cubic']


@pytest.mark.parametrize('points, reason', [
    ([], 'no points'),
    ([Waypoint(1.0, A([0.0, 0.0])), Waypoint(1.0, A([1.0, 0.0]))], 'not strictly increasing'),
    ([Waypoint(1.0, A([0.0, 0.0])), Waypoint(0.5, A([1.0, 0.0]))], 'not strictly increasing'),
    ([Waypoint(-1.0, A([0.0, 0.0]))], 'negative'),
    ([Waypoint(1.0, A([np.nan, 0.0]))], 'positions contain NaN or inf'),
    ([Waypoint(1.0, A([0.0, 0.0]), A([0.0, np.inf]))], 'velocities contain NaN or inf'),
    ([Waypoint(1.0, A([0.0]))], '1 positions for 2 joint names'),
    ([Waypoint(1.0, A([0.0, 0.0]), A([0.0, 0.0, 0.0]))], '3 velocities for 2 joint names'),
    ([Waypoint(1.0, A([0.0, 0.0]), None, A([0.0, 0.0]))], 'accelerations without velocities'),
    ([Waypoint(1.0, A([0.0, 0.0]), A([0.1, 0.0]))], 'nonzero velocities'),
])
def test_bad_goals_are_refused_with_one_line(points, reason) -> None:
    with pytest.raises(ValueError, match=reason) as exc:
        goal(points)
    assert '\n' not in str(exc.value)


def test_plan_without_goals_returns_the_base_setpoints_unchanged() -> None:
    base = JointViaPoints([[0.0, 0.0], [1.0, -1.0]], [2.0])
    plan = Plan(base)
    for tau in (0.0, 0.37, 1.0, 2.5):
        a, b = plan.sample(tau), base.sample(tau)
        assert a.t == b.t and np.array_equal(a.q, b.q) and np.array_equal(a.qd, b.qd)
        assert np.array_equal(a.qdd, b.qdd)


def test_plan_replaces_the_rest_from_the_new_start() -> None:
    base = JointViaPoints([[0.0, 0.0], [1.0, -1.0]], [2.0])
    plan = Plan(base)
    g1 = JointSpline(base.sample(1.0), goal([Waypoint(1.0, A([0.0, 0.0]))]))
    plan.replace(1.0, g1)
    np.testing.assert_array_equal(plan.sample(0.5).q, base.sample(0.5).q)
    np.testing.assert_array_equal(plan.sample(1.5).q, g1.sample(0.5).q)
    assert plan.duration == 2.0
    g2 = JointSpline(plan.sample(1.2), goal([Waypoint(2.0, A([3.0, 3.0]))]))
    plan.replace(1.2, g2)
    np.testing.assert_allclose(plan.sample(1.1).q, g1.sample(0.1).q, atol=1e-15)   # g1 still before 1.2
    np.testing.assert_allclose(plan.sample(1.2).q, g1.sample(0.2).q, atol=1e-15)  # continuous at the switch
    np.testing.assert_array_equal(plan.sample(5.0).q, [3.0, 3.0])
    assert plan.duration == pytest.approx(3.2)
    plan.replace(0.5, g1)   # an earlier start drops every later goal
    assert plan.starts == [0.5]


def test_a_feed_hold_stops_a_goal_and_the_resume_continues_it() -> None:
    # the publisher samples the plan through the feed hold's clock: goal time stands still too
    base = JointViaPoints([[0.0, 0.0], [0.0, 0.0]], [1.0])
    plan = Plan(base)
    plan.replace(0.0, JointSpline(base.sample(0.0), goal([Waypoint(2.0, A([1.0, -1.0]), A([0.0, 0.0]),
                                                                   A([0.0, 0.0]))])))
    clock = TrajectoryClock(0, ramp=0.5)
    clock.hold(500_000_000)
    frozen = [clock.sample(plan, s) for s in (500_000_000, 700_000_000, 900_000_000)]
    for sp in frozen:
        np.testing.assert_array_equal(sp.q, plan.sample(0.5).q)
        np.testing.assert_array_equal(sp.qd, [0.0, 0.0])
    clock.resume(1_000_000_000)
    later = clock.sample(plan, 1_100_000_000)
    assert 0.0 < later.qd[0] < plan.sample(0.5).qd[0]   # ramping back up from where it stopped
    np.testing.assert_allclose(clock.sample(plan, 10_000_000_000).q, [1.0, -1.0])


# -- positions-only goals: PCHIP velocities (not JTC's linear segments) -----------------------

def test_pchip_velocities_match_scipys_at_interior_knots() -> None:
    from scipy.interpolate import PchipInterpolator
    t = A([0.0, 0.4, 1.0, 1.3, 2.5, 3.0])
    q = A([[0.0, 0.0], [0.2, 1.0], [0.5, 1.0], [0.4, 1.5], [0.9, 1.2], [1.0, 1.0]])
    v = pchip_velocities(t, q)
    want = PchipInterpolator(t, q).derivative()(t)
    np.testing.assert_allclose(v[1:-1], want[1:-1], atol=1e-12)
    np.testing.assert_array_equal(v[[0, -1]], 0.0)
    assert v[2, 1] == 0.0 and v[2, 0] == 0.0    # a zero secant (joint 2), a sign change (joint 1)


def test_positions_only_goal_is_velocity_continuous_monotone_without_overshoot() -> None:
    start = Setpoint(0.0, A([0.1, 0.0]), A([0.05, -0.02]), A([0.0, 0.0]))
    qs = [[0.3, 0.1], [0.5, 0.15], [0.55, 0.4], [0.9, 0.3], [1.0, 0.3]]   # joint 1 monotone, joint 2 not
    ts = [0.5, 1.1, 1.6, 2.4, 3.0]
    pts = [Waypoint(t, A(q)) for t, q in zip(ts, qs, strict=True)]
    sp = JointSpline(start, goal(pts))
    assert sp.kinds == ['cubic'] * 5
    np.testing.assert_allclose(sp.sample(0.0).qd, start.qd, atol=1e-15)   # the start state's velocity
    h = 1e-7
    for p in pts[:-1]:
        before, after = sp.sample(p.t - h), sp.sample(p.t)
        np.testing.assert_allclose(after.q, p.q, atol=1e-12)
        np.testing.assert_allclose(before.qd, after.qd, atol=1e-5)   # no velocity step at a point
    np.testing.assert_allclose(sp.sample(3.0 - 1e-9).qd, 0.0, atol=1e-7)   # at rest at the end
    grid = np.linspace(0.0, 3.0, 3001)
    q = np.array([sp.sample(t).q for t in grid])
    after_first = grid >= 0.5
    assert np.all(np.diff(q[after_first, 0]) >= -1e-12)   # monotone where the data is
    for a, b, qa, qb in zip(ts, ts[1:], qs, qs[1:], strict=False):   # the start segment keeps the start's qd
        qa, qb = A(qa), A(qb)
        seg = q[(grid >= a) & (grid <= b)]
        lo, hi = np.minimum(qa, qb), np.maximum(qa, qb)
        assert np.all(seg >= lo - 1e-12) and np.all(seg <= hi + 1e-12), (a, b)   # no overshoot


def test_sample_arrays_is_sample() -> None:
    pts = [Waypoint(0.5, A([1.0, 0.0])), Waypoint(1.5, A([1.0, 2.0]))]
    for sp in (JointSpline(rest([0.0, 1.0]), goal(pts)),
               JointSpline(rest([0.0, 1.0]), goal([Waypoint(1.0, A([1.0, 2.0]), A([0.0, 0.0]),
                                                             A([0.0, 0.0]))]))):
        ts = np.linspace(0.0, 2.0, 41)
        q, qd, qdd = sp.sample_arrays(ts)
        for k, t in enumerate(ts):
            s = sp.sample(float(t))
            np.testing.assert_allclose(q[k], s.q, atol=1e-12)
            np.testing.assert_allclose(qd[k], s.qd, atol=1e-12)
            np.testing.assert_allclose(qdd[k], s.qdd, atol=1e-12)


# -- check_limits: a goal past a joint's limits is refused in one line -------------------------

@pytest.fixture(scope='module')
def lecture():
    return build_model(load_params(LECTURE))


def test_feasible_goal_passes_the_limit_check(lecture) -> None:
    q0 = A([0.3, 2.5])
    sp = JointSpline(rest(q0), goal([Waypoint(1.0, q0 + 0.10), Waypoint(2.0, q0 + 0.25),
                                     Waypoint(3.0, q0 + 0.15)]))
    check_limits(sp, lecture, 0.005)


def test_goal_past_the_effort_limit_is_refused_in_one_line(lecture) -> None:
    q0 = A([0.3, 2.5])
    sp = JointSpline(rest(q0), goal([Waypoint(0.2, q0 + [1.0, 0.0])]))
    with pytest.raises(ValueError) as exc:
        check_limits(sp, lecture, 0.005, t_offset=4.0)
    msg = str(exc.value)
    assert '\n' not in msg
    # a cubic from rest: the largest acceleration at the start, 6 x 1 rad / 0.2^2 s^2
    assert re.fullmatch(r'joint1 at t=4\.000 s: feed-forward torque -?\d+ N m exceeds its effort limit '
                        r'1000 N m', msg), msg


def test_position_and_velocity_limits(lecture) -> None:
    import copy
    model = copy.copy(lecture)
    model.velocity_limits = A([np.inf, 0.5])
    q0 = A([0.3, 2.5])
    slow = JointSpline(rest(q0), goal([Waypoint(2.0, q0 + [0.0, 0.5])]))   # peak speed 0.375 rad/s
    check_limits(slow, model, 0.005)
    fast = JointSpline(rest(q0), goal([Waypoint(1.0, q0 + [0.0, 0.5])]))   # peak 0.75 at t=0.5
    with pytest.raises(ValueError, match=r'^joint2 at t=0\.500 s: velocity 0\.75 exceeds its velocity limit '
                                         r'0\.5$'):
        check_limits(fast, model, 0.005)
    model.position_upper = A([np.inf, 2.8])
    with pytest.raises(ValueError, match=r'^joint2 at t=1\.000 s: position 3 is outside its limits '
                                         r'\[-inf, 2\.8\]$'):
        check_limits(fast, model, 0.005)


def test_a_huge_goal_is_sampled_a_bounded_number_of_times(lecture, monkeypatch) -> None:
    class Counting:
        dof, duration, calls = 2, 1e6, 0

        def sample(self, t: float) -> Setpoint:
            self.calls += 1
            return rest([0.3, 2.5])

    monkeypatch.setattr(joint_trajectory, 'MAX_LIMIT_SAMPLES', 500)
    traj = Counting()
    check_limits(traj, lecture, 0.005)
    assert traj.calls == 500


def test_goal_rate_takes_one_goal_per_min_period_of_state_time() -> None:
    from robot_control.core.joint_trajectory import GoalRate
    rate = GoalRate(0.1)
    assert rate.take(1_000_000_000) is None            # the first goal is taken
    why = rate.take(1_050_000_000)                      # 50 ms later: refused, the period not restarted
    assert why is not None and 'goal_min_period 0.1 s' in why and '0.050 s' in why
    assert rate.take(1_099_999_999) is not None
    assert rate.take(1_100_000_000) is None             # a full period after the taken one
    assert rate.take(1_100_000_000) is not None         # same state time: a flood between two states
    assert GoalRate(0.0).take(5) is None and all(GoalRate(0.0).take(5) is None for _ in range(3))
    with pytest.raises(ValueError, match='goal_min_period'):
        GoalRate(float('nan'))

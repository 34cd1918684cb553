"""JointSpline and Plan against closed-form values
(JTC's interpolation, robot_control/core/joint_trajectory.py)."""
from __future__ import annotations

import numpy as np
import pytest

from robot_control.core.joint_trajectory import JointGoal, JointSpline, Plan, Waypoint
from robot_control.core.trajectory import JointViaPoints, Setpoint, TrajectoryClock, quintic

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


def test_linear_where_only_positions() -> None:
    sp = JointSpline(rest([0.0, 1.0]), goal([Waypoint(0.5, A([1.0, 0.0])), Waypoint(1.5, A([1.0, 2.0]))]))
    assert sp.kinds == ['linear', 'linear']
    got = sp.sample(0.25)
    np.testing.assert_allclose(got.q, [0.5, 0.5])
    np.testing.assert_allclose(got.qd, [2.0, -2.0])
    np.testing.assert_array_equal(got.qdd, [0.0, 0.0])
    np.testing.assert_allclose(sp.sample(1.0).qd, [0.0, 2.0])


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
    assert sp.sample(0.0).q[0] == 1.0 and sp.kinds == ['linear']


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

"""The controller's activation blend and the ~/controller_state layout (no DDS)."""
from __future__ import annotations

import numpy as np

from robot_control.core.trajectory import Setpoint
from robot_control.nodes.computed_torque_controller import blend
from robot_control.ros.messages import CONTROLLER_STATE_POINTS, controller_state_msg, stamp_ns


def test_blend_is_a_quintic_hermite_fade() -> None:
    (h0, d0, dd0), (h1, d1, dd1) = blend(0.0)
    assert (h0, d0, dd0) == (1.0, 0.0, 0.0)          # the whole position offset, no slope, no curvature
    assert (h1, d1, dd1) == (0.0, 1.0, 0.0)          # the velocity offset as slope
    assert blend(1.0) == blend(7.0) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    end = blend(1.0 - 1e-9)
    assert np.allclose(end, ((0, 0, 0), (0, 0, 0)), atol=1e-6)   # continuous into "no offset"
    # the derivatives are the derivatives of the values (central differences)
    for t in (0.1, 0.37, 0.8):
        e = 1e-6
        for i in (0, 1):
            lo, mid, hi = blend(t - e)[i], blend(t)[i], blend(t + e)[i]
            assert abs((hi[0] - lo[0]) / (2 * e) - mid[1]) < 1e-6
            assert abs((hi[1] - lo[1]) / (2 * e) - mid[2]) < 1e-5
    assert all(0.0 <= blend(t / 100)[0][0] <= 1.0 for t in range(101))   # no overshoot of the position fade


def test_controller_state_message_layout() -> None:
    ref = Setpoint(1.0, np.array([1.0, 2.0]), np.array([0.1, 0.2]), np.array([0.01, 0.02]),
                   np.array([5.0, 6.0]))
    q, qd, tau = np.array([0.9, 2.1]), np.array([0.0, 0.3]), np.array([7.0, -8.0])
    msg = controller_state_msg(1_500_000_000, ['a', 'b'], ref, q, qd, tau)
    assert stamp_ns(msg.header.stamp) == 1_500_000_000 and list(msg.joint_names) == ['a', 'b']
    assert CONTROLLER_STATE_POINTS == ('reference', 'feedback', 'error', 'output') and len(msg.points) == 4
    r, f, e, o = msg.points
    assert (list(r.positions), list(r.velocities), list(r.accelerations), list(r.effort)) == (
        [1.0, 2.0], [0.1, 0.2], [0.01, 0.02], [5.0, 6.0])
    assert (list(f.positions), list(f.velocities)) == ([0.9, 2.1], [0.0, 0.3])
    assert np.allclose(e.positions, [0.1, -0.1]) and np.allclose(e.velocities, [0.1, -0.1])
    assert list(o.effort) == [7.0, -8.0] and not len(o.positions) and not len(f.effort) and not len(e.effort)
    no_ff = controller_state_msg(0, ['a', 'b'], Setpoint(0.0, q, qd, qd), q, qd, tau)
    assert not len(no_ff.points[0].effort)

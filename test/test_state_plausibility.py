"""The controller takes a stamp once, and refuses a position jump the arm cannot make."""
from __future__ import annotations

import collections

import numpy as np

from robot_control.nodes.computed_torque_controller import JUMP_MARGIN, ComputedTorqueController, jump_bound

PERIOD = 5_000_000


class Quiet:
    def warning(self, key: str, text: str) -> None:
        self.last = text


def core(bound: float = 0.5) -> ComputedTorqueController:
    c = ComputedTorqueController.__new__(ComputedTorqueController)
    c.counts = {'implausible_states': 0}
    c.seen, c.seen_order, c.last_state = set(), collections.deque(), None
    c.period_ns, c.joints, c.warn = PERIOD, ['a', 'b'], Quiet()
    c.jump_bound = np.array([bound, bound])
    return c


def test_jump_bound_from_finite_velocity_limits_else_the_parameter():
    b = jump_bound(np.array([2.0, np.inf]), 0.5, 0.005)
    np.testing.assert_allclose(b, [JUMP_MARGIN * 2.0 * 0.005, 0.5])


def test_a_stamp_is_answered_once():
    c = core()
    q = np.zeros(2)
    assert c._plausible(PERIOD, q)
    assert c._plausible(PERIOD, q)                # taken, not answered yet (it may wait for its setpoint)
    c._answered(PERIOD)
    assert not c._plausible(PERIOD, q)            # the same stamp, even the same state
    assert not c._plausible(PERIOD, q + 1.0)      # +1 rad with the real stamp
    assert c.counts['implausible_states'] == 2
    assert c._plausible(2 * PERIOD, q + 0.1)


def test_a_jump_beyond_the_bound_is_refused_and_the_last_taken_state_judges_the_next():
    c = core(0.5)
    assert c._plausible(0, np.zeros(2))
    assert not c._plausible(PERIOD, np.array([1.0, 0.0]))
    assert 'moved 1 rad' in c.warn.last
    assert c._plausible(2 * PERIOD, np.array([0.9, 0.0]))   # two periods since the last taken: 1 rad
    assert not c._plausible(3 * PERIOD, np.array([0.9, -0.6]))
    assert c.counts['implausible_states'] == 2


def test_after_an_activation_or_a_second_without_states_the_first_state_is_not_judged():
    c = core(0.5)
    assert c._plausible(0, np.zeros(2))
    c.last_state = None   # what on_activate does
    assert c._plausible(PERIOD, np.array([3.0, 0.0]))
    assert c._plausible(PERIOD + 1_000_000_001, np.array([-3.0, 0.0]))
    assert c.counts['implausible_states'] == 0

"""The setpoint stream's lead in lockstep (trajectory_publisher.stream_lead)."""
from __future__ import annotations

from robot_control.nodes.trajectory_publisher import LOCKSTEP_LEAD_POLLS, LOCKSTEP_MAX_LEAD_NS, stream_lead

MS = 1_000_000
LOOKAHEAD, MAX_LEAD = 200 * MS, 2500 * MS


def test_the_first_top_up_leads_by_lookahead() -> None:
    """No poll before: a plant clock's epoch stamp is no sim time passed."""
    assert stream_lead(LOOKAHEAD, 1_700_000_000 * 10**9, None, MAX_LEAD) == LOOKAHEAD


def test_a_poll_of_realtime_length_keeps_lookahead() -> None:
    assert stream_lead(LOOKAHEAD, 10_010 * MS, 10_000 * MS, MAX_LEAD) == LOOKAHEAD


def test_fast_sim_time_leads_by_polls_of_it_up_to_the_bound() -> None:
    # lockstep at 200 Hz, 1461 steps/s: 73 ms of sim time in a 10 ms poll, past what 0.2 s covers
    assert stream_lead(LOOKAHEAD, 10_073 * MS, 10_000 * MS, MAX_LEAD) == LOCKSTEP_LEAD_POLLS * 73 * MS
    assert stream_lead(LOOKAHEAD, 20_000 * MS, 10_000 * MS, MAX_LEAD) == MAX_LEAD


def test_the_bound_stays_inside_the_controllers_max_setpoint_ahead() -> None:
    """A lead past max_setpoint_ahead would have the controller drop the setpoints as implausible
    (a slow rate, a late poll: 10 Hz at 1500 steps/s is 1.5 s of sim time a poll)."""
    from robot_control.params.schema import SCHEMA
    assert LOCKSTEP_MAX_LEAD_NS < SCHEMA['max_setpoint_ahead'].default * 1e9 / 2

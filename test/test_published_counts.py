"""Published against recorded counts: a Ctrl-C in the middle of a publish leaves the count
exact to the one message it may have split (spin.publish_counted, runner.check_counts)."""
from __future__ import annotations

import pytest

from robot_control.launch.runner import check_counts
from robot_control.ros.spin import publish_counted


class _Publisher:
    """Counts what "went out"; raises KeyboardInterrupt after the send when told to, as a
    signal that arrives during rclpy's C publish does at the next bytecode."""

    def __init__(self, interrupt_after_send: bool = False) -> None:
        self.sent = 0
        self.interrupt = interrupt_after_send

    def publish(self, msg: object) -> None:
        self.sent += 1
        if self.interrupt:
            raise KeyboardInterrupt


def test_a_publish_counts_and_clears_its_flag() -> None:
    counts = {'setpoints': 0}
    pub = _Publisher()
    for _ in range(3):
        publish_counted(pub, object(), counts, 'setpoints')
    assert counts == {'setpoints': 3, 'setpoints_in_flight': 0} and pub.sent == 3


def test_an_interrupt_after_the_send_leaves_the_flag_set() -> None:
    counts = {'setpoints': 5}
    pub = _Publisher(interrupt_after_send=True)
    with pytest.raises(KeyboardInterrupt):
        publish_counted(pub, object(), counts, 'setpoints')
    assert pub.sent == 1 and counts == {'setpoints': 5, 'setpoints_in_flight': 1}


def _stats(setpoints: int, in_flight: int = 0) -> dict:
    pub = {'setpoint_messages': setpoints, 'setpoint_messages_in_flight': in_flight}
    return {'sim_plant': {'states': 10, 'clock': 10}, 'trajectory_publisher': pub,
            'computed_torque_controller': {'commands': 10, 'tracking_error_messages': 10}}


BAG = {'/joint_states': 10, '/clock': 10, '/effort_controller/commands': 10,
       '/computed_torque_controller/tracking_error': 10}


@pytest.mark.parametrize('setpoints, in_flight, recorded, whole', [
    (20, 0, 20, True),
    (20, 0, 21, False),    # one more in the bag than published, with no publish under way
    (20, 1, 21, True),     # the interrupted publish went out
    (20, 1, 20, True),     # it did not
    (20, 1, 22, False),
    (20, 1, 19, False),    # a message lost
])
def test_the_bag_is_whole_within_the_publish_in_flight(setpoints: int, in_flight: int, recorded: int,
                                                       whole: bool) -> None:
    out = check_counts(_stats(setpoints, in_flight), dict(BAG, **{'/desired_trajectory': recorded}),
                       'lockstep')
    assert out['all_recorded'] is whole
    row = out['topics']['/desired_trajectory']
    assert row['published'] == setpoints and row['recorded'] == recorded
    assert row.get('in_flight', 0) == in_flight

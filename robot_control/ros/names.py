"""Topic names and QoS of the stack, chosen on purpose.

Names are relative (ros2_control's conventions), so `__ns` and remaps move a whole stack;
the `*_TOPIC` forms are what they resolve to in the root namespace (tests, tools).

QoS, in short: the loop's topics are reliable and volatile (lockstep needs every message; a
late joiner must never receive an old effort command); setpoints are published
transient-local and read volatile; publishers keep 1000 samples so the recorder gets every
one; the loop's own readers keep 100 so a flood cannot push valid messages out. Why each
depth is what it is: the comments at the constants. See docs/architecture.md (namespaces
and remaps, QoS).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Topic names as the nodes use them: relative, as ros2_control's (joint_state_broadcaster's
#: `joint_states`, the forward command controller's `<controller>/commands`), so that `__ns`
#: moves a whole stack and remaps work. The controller publishes its error on `~/tracking_error`.
STATE_NAME = 'joint_states'
COMMAND_NAME = 'effort_controller/commands'
#: plant.mode servo: position references, as ros2_control's forward position controller takes them
POSITION_COMMAND_NAME = 'position_controller/commands'
SETPOINT_NAME = 'desired_trajectory'
#: The arm's URDF (std_msgs/String, latched), as robot_state_publisher names it: viewers draw it
ROBOT_DESCRIPTION_NAME = 'robot_description'
CONTROLLER_NAME = 'computed_torque_controller'
# how a peer names the controller's ~/tracking_error
TRACKING_ERROR_NAME = f'{CONTROLLER_NAME}/tracking_error'
#: The same names resolved in the root namespace: what a stack without `__ns` uses, and its bag holds.
STATE_TOPIC = '/' + STATE_NAME
COMMAND_TOPIC = '/' + COMMAND_NAME
POSITION_COMMAND_TOPIC = '/' + POSITION_COMMAND_NAME
SETPOINT_TOPIC = '/' + SETPOINT_NAME
TRACKING_ERROR_TOPIC = '/' + TRACKING_ERROR_NAME
#: The plant's feed hold: trajectory time stands still while the plant is in its safe action.
FEED_HOLD_TOPIC = 'feed_hold'

#: joint_states, commands, tracking error: reliable, keep-last 10, volatile. Lockstep needs every
#: message; a late joiner must never receive an old effort command. Subscribers that act on the
#: newest state keep 10.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = STATE_QOS
#: The control loop's own readers (the controller's states, the plant's commands, the trajectory
#: publisher's states) keep 100: under a flood of 3000 malformed messages a second, 10 samples are
#: 3.3 ms, less than a period, so garbage pushed valid states out before they were taken; 100 are
#: 33 ms, beyond max_late_periods. Their nodes take every queued message at each wake-up; valid
#: messages alone fill more than 10 samples only in a stall of over 10 periods (50 ms), when the
#: plant is in its safe action anyway.
STATE_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
COMMAND_SUB_QOS = STATE_SUB_QOS
#: Setpoints: the publisher is reliable, keep-last 5000, transient-local, so a late joiner that asks
#: for it gets the setpoints already sent; the controller and the recorder ask for volatile
#: (SETPOINT_SUB_QOS), so a `ros2 topic pub` with its defaults (reliable, volatile) matches them
#: too. The start barrier makes sure the first setpoints are not lost: the trajectory publisher
#: is ready only once its writer has matched its readers. At 1 kHz the writer sends a second of
#: setpoints and more (the lookahead, the resends after each feed hold): a history of 1000 wrapped
#: past an unacknowledged sample while the recorder waited for a CPU, and the bag lost some.
SETPOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
SETPOINT_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
#: A reliable writer drops an unacknowledged sample once its history is full, and the recorder
#: must get every one. 100 (0.5 s of lockstep) lost 2 of 720k commands and clock messages in an
#: hour's soak beside a load of 7, with the recorder niced; 1000 is 4.5 s of lockstep, 5 s of
#: realtime.
PUBLISHER_DEPTH = 1000
STATE_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
                           reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
COMMAND_PUB_QOS = STATE_PUB_QOS
#: /clock: reliable keep-last 1000 publisher, compatible with rclpy's best-effort time source.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: Feed hold changes: few, and each one matters (a trajectory publisher that starts later gets them too).
FEED_HOLD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /robot_description: one latched message, as robot_state_publisher offers it.
ROBOT_DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A node's one "all matched" message (ReadyAnnouncer): latched, so a plant that starts later still gets it.
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


def command_name(plant_mode: str) -> str:
    """The command topic (relative) of a plant mode: efforts, or the servo's position references."""
    return POSITION_COMMAND_NAME if plant_mode == 'servo' else COMMAND_NAME


#: Goals, private as JTC's `~/joint_trajectory`; `ros2 topic pub`'s defaults (reliable, volatile, 10).
GOAL_NAME = '~/joint_trajectory'
GOAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

#: Goal events: latched, and ten deep so that a reader does not lose 'preempted' to the 'accepted' after it.
GOAL_STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: The command interface's claim (docs/lifecycle.md): `<command topic>/claim`, std_msgs/Header with
#: frame_id the active controller's fully qualified node name and stamp its activation time (system
#: clock; 0: released). Latched, so a controller started later learns who holds the interface; the
#: holder re-publishes it every CLAIM_HEARTBEAT s, and a claim not heard for CLAIM_LEASE s (or whose
#: node has no claim publisher left) is dead. Readers keep 10: a keyless topic's history is shared
#: by all writers, so depth 1 would let one controller's release push out another's claim.
CLAIM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLAIM_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLAIM_HEARTBEAT = 0.25
CLAIM_LEASE = 2.0


def claim_name(command: str) -> str:
    """The claim topic of a command topic (relative or resolved)."""
    return f'{command}/claim'


def claim_refusal(holder: str, command: str) -> str:
    """The one line of an activation refused because ``holder`` is active on ``command``."""
    return (f'activate refused: {holder} is active on {command}; deactivate it first or use --switch-from '
            f'{holder.lstrip("/")}')

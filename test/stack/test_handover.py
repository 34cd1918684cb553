"""A switch at a state stamp (docs/lifecycle.md, handover): the active controller answers the
states before ``handover.stop_at`` and deactivates itself there; the one taking over, activated
beforehand with ``handover.start_at``, answers from it. On the lecture's 2R arm with 300 ms
between each of the calls: no state unanswered, none answered twice. Lockstep, so that a
starved controller cannot lose a state (a loaded realtime run had 873 safe steps in 1200
states); the protocol does not depend on the clock (realtime figures: docs/lifecycle.md).
"""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
from support.stack import CONFIG, REPO, bag_messages
from trajectory_msgs.msg import JointTrajectory

from robot_control.nodes.computed_torque_controller import DISCOVERY_AGE
from robot_control.ros.messages import command_stamp, stamp_ns
from robot_control.testing import Stack, collect_qos

CTL = 'computed_torque_controller'
SECOND = 'pd_gravity_controller'
WAIT = 120.0
PERIOD_NS = 5_000_000


def _bag_stamps(bag) -> tuple[list[int], list[int]]:
    """(state stamps, answered state stamps) as the bag has them: the test node's own readers can
    lose samples when a loaded machine starves this process, the recorder keeps a deep history."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    states = [stamp_ns(m.header.stamp) for m in bag_messages(bag, '/joint_states', JointState)]
    answered = [command_stamp(m) for m in bag_messages(bag, '/effort_controller/commands', Float64MultiArray)]
    return states, sorted(answered)


def _unanswered(states: list[int], commands: list[int], at: int) -> list[int]:
    """The states within 20 periods of the handover stamp that no command answers."""
    answered = set(commands)
    return [t for t in states if abs(t - at) <= 20 * PERIOD_NS and t not in answered]


def _rig(tmp_path, duration: float) -> Stack:
    return Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10,
                 com_error=0.05, realtime_priority=0, duration=duration, hold=True, work_dir=tmp_path / 'w')


def test_a_handover_at_a_stamp_with_300_ms_between_the_calls(tmp_path) -> None:
    with _rig(tmp_path, 0.0) as stack:
        node = stack.node
        stack.add_controller(SECOND, 'pd_gravity')
        second = node.collect(JointTrajectory, f'/{SECOND}/controller_state', collect_qos())
        node.wait_matched(second)
        time.sleep(DISCOVERY_AGE)   # held: the newcomer's first activation would wait for it
        stack.release()
        stack.states.wait_count(150, WAIT, 'states')
        # lockstep runs faster than real time: far enough ahead that the calls come before it
        at = stamp_ns(stack.states.msgs[-1].header.stamp) + 10_000_000_000
        # refused: the wrong side, or a stamp already passed
        assert not node.set_parameters(SECOND, {'handover.stop_at': at})[0].successful
        late = node.set_parameters(CTL, {'handover.stop_at': 1})[0]
        assert not late.successful and 'is not after the newest state' in late.reason, late.reason
        assert node.set_parameters(CTL, {'handover.stop_at': at})[0].successful
        time.sleep(0.3)
        assert node.set_parameters(SECOND, {'handover.start_at': at})[0].successful
        time.sleep(0.3)
        assert node.change_state(SECOND, 'activate')   # while the first still holds the claim
        second.wait(lambda m: any(stamp_ns(x.header.stamp) >= at + 100 * PERIOD_NS for x in m), WAIT,
                    'commands of the second controller')
        assert (node.lifecycle_state(CTL), node.lifecycle_state(SECOND)) == ('inactive', 'active')
        stack.stop()
        plant, ctl, sec = stack.stats['sim_plant'], stack.stats[CTL], stack.stats[SECOND]
        states, stamps = _bag_stamps(stack.bag)
        first = next(x for x in second.msgs if stamp_ns(x.header.stamp) >= at)
        run = stack.run_data()   # the bag: the recorder found the second controller's tracking errors
    print(f"handover at t={at / 1e9:.3f} s; plant: {plant['safe_steps']} safe steps, "
          f"{plant['late_steps']} late, {plant['unpaired_commands']} unpaired")
    # no state answered twice; (a loaded machine may make any realtime command late, and a late one
    # counts as unpaired at the plant: the handover itself is judged here)
    assert len(set(stamps)) == len(stamps)
    assert ctl['handovers_given'] == 1 and sec['handovers_taken'] == 1 and ctl['claims_lost'] == 0
    # the old one answered up to the stamp, the new one from it: the commands have no hole there
    assert _unanswered(states, stamps, at) == []
    assert stamp_ns(first.header.stamp) - at < 3 * PERIOD_NS
    who = [run.controllers[c] for c in run.row_controller]
    k = int(np.searchsorted(run.state_stamp_ns, at))
    assert set(who[:k]) == {CTL} and set(who[k:]) == {SECOND}, (k, len(who))


def test_switch_from_hands_over_at_a_stamp_and_never_brakes(tmp_path) -> None:
    """`robot-control controller activate --switch-from`, back and forth."""
    with _rig(tmp_path, 0.0) as stack:
        stack.add_controller(SECOND, 'pd_gravity')
        time.sleep(DISCOVERY_AGE)
        stack.release()
        stack.states.wait_count(150, WAIT, 'states')
        a, b = SECOND, CTL
        ats: list[int] = []
        for _ in range(2):
            r = subprocess.run([str(REPO / '.venv/bin/robot-control'), 'controller', 'activate', a,
                                '--switch-from', b], env=stack.env, capture_output=True, text=True,
                               timeout=120)
            said = f'/{b} deactivated, /{a} activated: handover at the state'
            assert r.returncode == 0 and said in r.stdout, r.stdout + r.stderr
            a, b = b, a
            ats.append(int(round(float(r.stdout.rsplit('t=', 1)[1].split()[0]) * 1e9)))
        n = len(stack.commands)
        stack.commands.wait_count(n + 100, WAIT, 'commands after the switches')
        stack.stop()
        plant = stack.stats['sim_plant']
        states, stamps = _bag_stamps(stack.bag)
    print(f"plant: {plant['safe_steps']} safe steps, {plant['late_steps']} late, "
          f"{plant['unpaired_commands']} unpaired")
    assert len(set(stamps)) == len(stamps)   # no state answered twice
    for at in ats:
        assert _unanswered(states, stamps, at) == [], at
    assert stack.stats[CTL]['handovers_given'] == 1 == stack.stats[SECOND]['handovers_given']


if __name__ == '__main__':
    raise SystemExit(pytest.main([__file__, '-x', '-q', '-s']))

"""The controller as a managed (lifecycle) node, with real nodes over DDS (robot_control.testing).

Lockstep stacks on the lecture's 2R arm, fast case: deactivating the controller stops its
commands (the plant times out each state and brakes, with a feed hold); activating it again
starts from the measured position, not the setpoint the arm left; a second controller
(pd_gravity, another node name) takes over and hands back on the running plant with no
safe step and one command per state; ~/controller_state carries reference, feedback, error
and output.
"""
from __future__ import annotations

import signal
import time
from collections.abc import Callable

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray
from support.stack import CONFIG, bag_messages
from trajectory_msgs.msg import JointTrajectory

from robot_control.nodes.computed_torque_controller import DISCOVERY_AGE
from robot_control.params.config import build_trajectory, load_params
from robot_control.ros.messages import command_stamp, stamp_ns
from robot_control.testing import Stack, collect_qos

CTL = 'computed_torque_controller'
SECOND = 'pd_gravity_controller'
STATE_WAIT = 120.0   # wall seconds for a stretch of sim time on a loaded 2-core machine
PERIOD_NS = 5_000_000


def _stamps(msgs) -> list[int]:
    return [stamp_ns(m.header.stamp) for m in msgs]


def _controller_states(stack: Stack, name: str):
    return stack.node.collect(JointTrajectory, f'/{name}/controller_state', collect_qos())


def test_deactivate_brakes_the_plant_and_activate_starts_from_the_measured_position(tmp_path) -> None:
    # command_timeout 0.2 s: while inactive the lockstep plant times out every state (5 states/s of wall
    # time);
    # 4 s of sim time: a starved test node sees the states late, the deactivation must still come mid-run
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10, com_error=0.05,
               command_timeout=0.2, duration=4.0, hold=True, work_dir=tmp_path / 'w') as stack:
        cs = _controller_states(stack, CTL)
        node = stack.node
        assert node.lifecycle_state(CTL) == 'active'          # the runner's autostart
        assert not node.change_state(CTL, 'activate')           # not a transition of 'active': refused
        assert node.lifecycle_state(CTL) == 'active'
        stack.release()
        stack.states.wait_count(100, STATE_WAIT, 'states')      # t = 0.5 s: the arm moves fast
        assert node.change_state(CTL, 'deactivate')
        assert node.lifecycle_state(CTL) == 'inactive'
        # the test node may still be receiving commands sent before: wait until states go unanswered
        stack.states.wait(
            lambda m: sum(stamp_ns(s.header.stamp) > max(command_stamp(c) for c in stack.commands.msgs)
                          for s in m) >= 3,
            STATE_WAIT, 'unanswered states')
        n_off = len(stack.commands)
        last_cmd = max(command_stamp(c) for c in stack.commands.msgs)
        stack.states.wait_count(len(stack.states) + 8, STATE_WAIT, 'states while inactive')
        off_states = [s for s in stack.states.msgs if stamp_ns(s.header.stamp) > last_cmd]
        assert len(stack.commands) == n_off                     # no command while inactive
        braked = off_states[2:]                                 # the plant's first safe step, then braked
        assert len(braked) >= 5 and all(np.all(np.array(s.velocity) == 0.0) for s in braked)
        assert all(np.array_equal(s.position, braked[0].position) for s in braked)   # held where it stopped
        n_cs = len(cs)
        # controller_state: only while active
        assert all(stamp_ns(m.header.stamp) <= last_cmd for m in cs.msgs)
        # cleanup and configure again on the running plant, then activate
        assert node.change_state(CTL, 'cleanup') and node.lifecycle_state(CTL) == 'unconfigured'
        assert not node.change_state(CTL, 'activate')           # unconfigured: configure first
        assert node.change_state(CTL, 'configure') and node.lifecycle_state(CTL) == 'inactive'
        assert len(stack.commands) == n_off and len(cs) == n_cs
        assert all(command_stamp(c) <= last_cmd for c in stack.commands.msgs)
        assert node.change_state(CTL, 'activate') and node.lifecycle_state(CTL) == 'active'
        first = cs.wait(lambda m: m[n_cs:] and m[n_cs], STATE_WAIT, 'a controller state after activation')
        ref, fb = first.points[0], first.points[1]
        here = next(s for s in stack.states.msgs if s.header.stamp == first.header.stamp)
        # the first answer after activation holds the measured position, at rest (the stream is in feed hold)
        assert np.allclose(ref.positions, here.position, rtol=0, atol=1e-12)   # to rounding: sp + (q - sp)
        assert np.array_equal(fb.positions, here.position)
        assert np.all(np.abs(ref.velocities) < 1e-12) and np.all(np.abs(ref.accelerations) < 1e-9)
        stack.wait_done()
        plant, ctl = stack.stats['sim_plant'], stack.stats[CTL]
    assert plant['timeouts'] >= 8 and plant['safe_steps'] >= 8 and plant['feed_holds'] >= 1
    assert plant['unpaired_commands'] == 0 and plant['saturated_steps'] == 0
    assert (ctl['activations'], ctl['deactivations'], ctl['lifecycle']) == (2, 1, 'active')
    assert ctl['states_inactive'] >= 8
    log = stack_log = (tmp_path / 'w' / f'{CTL}.log').read_text()
    assert 'deactivated after' in log and 'start at t=' in stack_log
    # after the restart the arm is brought back to the (resumed) trajectory: no saturation, bounded error
    e = np.array([m.points[2].positions for m in cs.msgs[n_cs:]])
    assert np.max(np.abs(e)) < 0.05


def _run_in_bursts(stack: Stack, name: str, done: Callable[[], bool]) -> None:
    """Let controller ``name`` (SIGSTOPped) run in bursts until ``done()``, the test node catching
    up after each; it stays stopped. The lockstep plant waits for its commands, so the sim goes no
    further: a lockstep plant runs as fast as the CPUs allow, and a starved test node could
    otherwise see its states hundreds of steps late. A burst is 10 ms, and doubles (to 0.32 s)
    while one brings no state: beside busy workers a 10 ms burst may end before the controller
    gets a CPU at all."""
    proc = stack.procs[name]
    deadline = time.monotonic() + STATE_WAIT
    burst = 0.01
    while not done():
        assert time.monotonic() < deadline, \
            f'{name} in bursts: not there within {STATE_WAIT:g} s ({len(stack.states)} states seen)'
        before = len(stack.states)
        proc.send_signal(signal.SIGCONT)
        time.sleep(burst)
        proc.send_signal(signal.SIGSTOP)
        seen = -1
        while seen != len(stack.states):   # what is in flight lands
            seen = len(stack.states)
            time.sleep(0.05)
        burst = 0.01 if seen > before else min(2 * burst, 0.32)
    proc.send_signal(signal.SIGCONT)   # running again: the switch's lifecycle calls need it


def test_a_second_controller_takes_over_and_hands_back_on_the_running_plant(tmp_path) -> None:
    # command_timeout 30 s: a controller held in SIGSTOP holds the lockstep plant, not a timeout.
    # 6 s (1201 states; the case moves for 2 s, then holds its end): a starved test node sees the
    # states late, so a burst can run on past the 150 it waits for (L33: the first controller had
    # answered 372 of a 2 s run's 401, and the second found 29 left of the 100 it needs)
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10, com_error=0.05,
               command_timeout=30.0, duration=6.0, hold=True, work_dir=tmp_path / 'w') as stack:
        node = stack.node
        stack.add_controller(SECOND, 'pd_gravity')
        assert node.lifecycle_state(SECOND) == 'inactive'       # autostart false: configured, no commands
        cs = {n: _controller_states(stack, n) for n in (CTL, SECOND)}
        node.wait_matched(*cs.values())
        stack.procs[CTL].send_signal(signal.SIGSTOP)
        try:
            stack.release()
            # t >= 0.75 s: the second's setpoints began
            _run_in_bursts(stack, CTL, lambda: len(stack.states) >= 150)
            assert node.change_state(CTL, 'deactivate') and node.change_state(SECOND, 'activate')
            stack.procs[SECOND].send_signal(signal.SIGSTOP)
            _run_in_bursts(stack, SECOND, lambda: len(cs[SECOND]) >= 100)
            assert node.change_state(SECOND, 'deactivate') and node.change_state(CTL, 'activate')
        finally:
            for name in (CTL, SECOND):
                stack.procs[name].send_signal(signal.SIGCONT)
        stack.wait_done()
        plant = stack.stats['sim_plant']
        # who answered, as the test node saw it: a starved test process can miss samples (the writers
        # keep a short history), so states and commands come from the bag, which the recorder keeps whole
        ctl_stamps, second_stamps = _stamps(cs[CTL].msgs), _stamps(cs[SECOND].msgs)
        cs_first = cs[SECOND].msgs[0]
        data = stack.run_data()
        commands = bag_messages(stack.bag, '/effort_controller/commands', Float64MultiArray)
    logs = ''.join(ln for n in ('sim_plant', CTL, SECOND) for ln in (tmp_path / 'w' / f'{n}.log').open()
                   if 'WARN' in ln or 'ERROR' in ln or 'activated' in ln or 'start at' in ln)
    # one command per state, from one controller at a time, and the plant never waited out a state
    assert plant['safe_steps'] == 0 and plant['timeouts'] == 0 and plant['unpaired_commands'] == 0, \
        (plant, logs)
    assert plant['commands'] == plant['states'] == 1201 and plant['late_commands'] == 0
    states = [int(s) for s in data.state_stamp_ns]
    answered = [command_stamp(c) for c in commands]
    assert len(states) == 1201 and sorted(answered) == states, \
        ([s for s in set(answered) if answered.count(s) > 1], logs)
    assert not set(ctl_stamps) & set(second_stamps)
    assert set(ctl_stamps) | set(second_stamps) <= set(states) and len(ctl_stamps) + len(second_stamps) >= 900
    assert len(second_stamps) >= 100 and second_stamps == sorted(second_stamps)
    # the first stamp each side answered as seen (a missed sample moves it later, within 10 steps)
    handover = [second_stamps[0], min(s for s in ctl_stamps if s > second_stamps[-1])]
    tau = dict(zip(states, data.tau, strict=True))
    k = states
    dtau = {b: np.abs(tau[b] - tau[a]) for a, b in zip(k, k[1:], strict=False)}
    normal = max(float(np.max(v)) for s, v in dtau.items()
                 if all(abs(s - h) > 10 * PERIOD_NS for h in handover))
    for h in handover:
        # the new law's first command may differ from the old one's last; after it, no jump: each change
        # from step to step is within what either law does on its own along the trajectory
        after = [float(np.max(dtau[s])) for s in k if h < s <= h + 40 * PERIOD_NS]
        assert max(after) <= normal, (h, max(after), normal)
    # the taking-over controller started from where the arm was measured (its first answers came in
    # bursts the test node caught up with, so none of them is missed)
    row = states.index(stamp_ns(cs_first.header.stamp))
    assert np.allclose(cs_first.points[0].positions, data.q[row], rtol=0, atol=1e-12)
    print(f'handover stamps {handover}; step-to-step |dtau| max elsewhere {normal:.2f} N m; '
          f'first-command jumps {[float(np.max(dtau[h])) for h in handover]} N m')


def test_a_realtime_switch_never_has_two_controllers_answer_a_state(tmp_path) -> None:
    """Realtime (normal scheduling; timing is not judged here): whatever the gap between the two
    calls, no state gets commands from both controllers, and the newcomer starts from the arm."""
    # both switches must come within the run: 60 s, stopped once they are done (a 4 s run once ended
    # before the newcomer's activation, and a 10 s one before its first command, stop 26)
    with Stack(CONFIG, case='fast', law='computed_torque', mode='realtime', mass_error=0.10, com_error=0.05,
               realtime_priority=0, duration=60.0, hold=True, work_dir=tmp_path / 'w') as stack:
        node = stack.node
        stack.add_controller(SECOND, 'pd_gravity')
        cs = {n: _controller_states(stack, n) for n in (CTL, SECOND)}
        node.wait_matched(*cs.values())
        time.sleep(DISCOVERY_AGE)   # held: the newcomer's activation would wait that long into the 4 s run
        stack.release()
        stack.states.wait_count(150, STATE_WAIT, 'states')
        assert node.change_state(CTL, 'deactivate') and node.change_state(SECOND, 'activate')
        cs[SECOND].wait_count(40, STATE_WAIT, 'commands of the second controller')
        assert node.change_state(SECOND, 'deactivate') and node.change_state(CTL, 'activate')
        back = len(cs[CTL])
        cs[CTL].wait_count(back + 40, STATE_WAIT, 'commands of the first controller again')
        stack.stop()
        plant, first = stack.stats['sim_plant'], cs[SECOND].msgs[0]
        stamps = [command_stamp(c) for c in stack.commands.msgs]
        # that state from the bag: the test node's own collector may miss one under load (L15)
        data = stack.run_data()
        row = int(np.flatnonzero(data.state_stamp_ns == stamp_ns(first.header.stamp))[0])
        here_q, here_qd = data.q[row], data.qd[row]
        ctl_stamps, second_stamps = _stamps(cs[CTL].msgs), _stamps(cs[SECOND].msgs)
    assert plant['unpaired_commands'] == 0
    assert len(set(stamps)) == len(stamps)
    assert not set(ctl_stamps) & set(second_stamps) and len(second_stamps) >= 40
    # (setpoint + (measured - setpoint): equal to rounding)
    assert np.allclose(first.points[0].positions, here_q, rtol=0, atol=1e-12)
    assert np.allclose(first.points[0].velocities, here_qd, rtol=0, atol=1e-12)


def test_controller_state_holds_reference_feedback_error_and_output(tmp_path) -> None:
    # the recorder records it when asked (not by default: its fields are in the bag already)
    topics = ['joint_states', 'effort_controller/commands', 'desired_trajectory', 'tracking_error',
              'controller_state',
              'feed_hold', '/clock']
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10, com_error=0.05,
               hold=True, work_dir=tmp_path / 'w', bag=tmp_path / 'bag',
               params={'bag_recorder': {'topics': topics}}) as stack:
        cs = _controller_states(stack, CTL)
        stack.node.wait_matched(cs)
        stack.release()
        stack.wait_done()
        states = {stamp_ns(s.header.stamp): s for s in stack.states.msgs}
        errors = {stamp_ns(e.header.stamp): e for e in stack.errors.msgs}
        commands = {command_stamp(c): c for c in stack.commands.msgs}
        msgs = cs.msgs
        published = stack.stats[CTL]['controller_state_messages']
    params = load_params(CONFIG, 'trajectory_publisher')
    from robot_control.params.config import build_model
    traj = build_trajectory(params, build_model(params), 'fast')
    # one per state; the test node's collectors may miss the tail (received as the stack stops)
    assert published == 401 and len(msgs) >= 300 and _stamps(msgs) == sorted(_stamps(msgs))
    checked = 0
    for m in msgs:
        ns = stamp_ns(m.header.stamp)
        ref, fb, err, out = m.points
        if ns not in states or ns not in errors or ns not in commands:
            continue
        checked += 1
        s, e = states[ns], errors[ns]
        assert list(m.joint_names) == list(s.name)
        assert np.array_equal(fb.positions, s.position) and np.array_equal(fb.velocities, s.velocity)
        assert np.array_equal(err.positions, e.position) and np.array_equal(err.velocities, e.velocity)
        assert np.array_equal(out.effort, commands[ns].data) and np.array_equal(out.effort, e.effort)
        assert np.array_equal(np.subtract(ref.positions, fb.positions), err.positions)
        want = traj.sample(ns / 1e9)
        assert np.allclose(ref.positions, want.q, atol=1e-9) and np.allclose(ref.velocities, want.qd,
                                                                             atol=1e-9)
        assert np.allclose(ref.accelerations, want.qdd, atol=1e-6)
        assert not len(fb.accelerations) and not len(out.positions)
    assert checked >= 300
    from robot_control.bag.info import bag_info
    counts = {t['name']: (t['type'], t['count']) for t in bag_info(tmp_path / 'bag')['topics']}
    assert counts[f'/{CTL}/controller_state'] == ('trajectory_msgs/msg/JointTrajectory', 401)


if __name__ == '__main__':
    raise SystemExit(pytest.main([__file__, '-x', '-q']))

"""Realtime dependability against the real nodes over DDS (loopback, private domain).

Command pairing, late commands, a stalled plant, the feed hold after a stopped controller,
real-time scheduling (and its fallback), and the runner's verdict on a degraded run.
The test process's own node plays the controller where a test needs to decide exactly
what each command is.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.stack import (
    CHILD_ENV,
    CONFIG,
    CONTROLLER,
    PLANT,
    REPO,
    START_TIMEOUT,
    TRAJECTORY,
    Launcher,
    TestNode,
    runner_children,
    wait_until,
)

from robot_control.launch.runner import CLEAN_EXITS
from robot_control.ros.messages import command_msg, parse_feed_hold, stamp_ns
from robot_control.ros.names import (
    COMMAND_QOS,
    COMMAND_TOPIC,
    FEED_HOLD_QOS,
    FEED_HOLD_TOPIC,
    STATE_QOS,
    STATE_TOPIC,
    TRACKING_ERROR_TOPIC,
)

PERIOD_NS = 5_000_000
REPLY_TIMEOUT = 10.0


def plant_args(timing: str, duration: float, stats: Path, *extra: str, wait_for: int = 1) -> list[str]:
    out: list[str] = []
    for p in (f'plant.timing:={timing}', f'plant.duration:={duration}', f'wait_for_subscribers:={wait_for}',
              f'stats_file:={stats}', 'case:=fast', *extra):
        out += ['-p', p]
    return out


def stats_of(path: Path) -> dict:
    return json.loads(path.read_text())


# ---------------------------------------------------------------------------------------------
# command pairing
# ---------------------------------------------------------------------------------------------

def test_lockstep_ignores_injected_commands_and_applies_only_the_answer(launch: Launcher, ros: TestNode,
                                                                        tmp_path: Path) -> None:
    """Each state is answered with a distinct effort; a second publisher injects strays (no stamp,
    a stamp of no state, a repeat for an answered state). Every step must use its own answer."""
    answer = lambda k: [float(k), -float(k)]  # noqa: E731 - small, distinct, within limits
    cmd_pub = ros.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    stray = ros.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    injected = []

    def respond(msg: JointState) -> None:
        ns = stamp_ns(msg.header.stamp)
        k = ns // PERIOD_NS
        if k == 0:
            wait_until(lambda: cmd_pub.get_subscription_count() >= 1 and stray.get_subscription_count() >= 1,
                       START_TIMEOUT, 'the plant command match')
        if k in (5, 6, 7, 8, 9):  # strays first, then the real answer
            strays = [Float64MultiArray(data=[777.0, 777.0]),
                      command_msg(ns + 1, np.array([777.0, 777.0])),
                      command_msg(ns - PERIOD_NS, np.array([777.0, 777.0]))]
            for m in strays:
                stray.publish(m)
            injected.extend(strays)
        cmd_pub.publish(command_msg(ns, np.array(answer(k))))

    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS, on_message=respond)
    stats = tmp_path / 'plant.json'
    plant = launch.start('sim_plant', PLANT,
                         *plant_args('lockstep', 0.1, stats, 'plant.command_timeout:=5.0'))
    assert plant.wait(START_TIMEOUT + 30) == 0, plant.tail()
    msgs = states.wait_count(21, REPLY_TIMEOUT, 'states')
    # JointState.effort of state k+1 is the effort applied over step k: the answer to state k
    for k in range(20):
        np.testing.assert_array_equal(msgs[k + 1].effort, answer(k), err_msg=f'step {k}')
    s = stats_of(stats)
    assert len(injected) == 15
    wait_until(lambda: True, 0.1, '')
    assert s['unpaired_commands'] == 15, s
    assert (s['commands'], s['timeouts'], s['safe_steps']) == (21, 0, 0), s
    assert plant.lines('effort command ignored: it answers no pending state'), plant.tail()


def test_realtime_holds_a_late_command_one_period_then_brakes_and_resumes(launch: Launcher, ros: TestNode,
                                                                          tmp_path: Path) -> None:
    """The test node answers every state at once, but skips states 100-104 and answers state 110
    with the stamp of state 108. The plant applies the last answer for max_late_periods (1), then
    brakes (feed hold), and resumes on the first on-time answer."""
    cmd_pub = ros.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    first_ns: list[int] = []

    def respond(msg: JointState) -> None:
        ns = stamp_ns(msg.header.stamp)
        if not first_ns:
            wait_until(lambda: cmd_pub.get_subscription_count() >= 1, START_TIMEOUT,
                       'the plant command match')
            first_ns.append(ns)
        k = (ns - first_ns[0]) // PERIOD_NS
        if 100 <= k <= 104:
            return
        if k == 110:
            # late: state 108 (answered already)
            cmd_pub.publish(command_msg(ns - 2 * PERIOD_NS, np.zeros(2)))
        cmd_pub.publish(command_msg(ns, np.array([150.0, 40.0])))

    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS, on_message=respond)
    holds = ros.collect(DiagnosticArray, FEED_HOLD_TOPIC, FEED_HOLD_QOS)
    stats = tmp_path / 'plant.json'
    plant = launch.start('sim_plant', PLANT, *plant_args('realtime', 1.0, stats, 'plant.max_late_periods:=1'))
    assert plant.wait(START_TIMEOUT + 30) == 0, plant.tail()
    s = stats_of(stats)
    # every period is published or, when a loaded machine wakes the plant late, counted as missed
    assert s['completed'] and s['states'] + s['missed_ticks'] == 201, s
    # five unanswered states: one held period, then the safe action until an on-time answer
    assert s['late_steps'] >= 1 and s['safe_steps'] >= 4, s
    # each hold is said when it starts and when it ends; a loaded machine may end the run held
    n_holds = s['feed_holds']
    assert n_holds >= 1 and 2 * n_holds - 1 <= s['feed_hold_messages'] <= 2 * n_holds, s
    msgs = states.msgs
    by_k = {(stamp_ns(m.header.stamp) - first_ns[0]) // PERIOD_NS: m for m in msgs}
    if 110 in by_k:   # (a loaded plant may miss that tick: then no late answer was sent)
        assert s['unpaired_commands'] >= 1, s   # the repeated answer to state 108
    braked = [k for k in range(101, 110) if k in by_k and all(v == 0.0 for v in by_k[k].velocity)]
    assert braked, 'the plant did not brake while commands were missing'
    # the hold's end: the latched topic keeps one message, so a test node that takes them late
    # sees only the newest of the two (Q2, quiet, three workers); the plant's stats count both
    # A run that ends in a later hold (a loaded machine: 2 n - 1 messages) has that hold's start as
    # its newest message (L21): then the plant's log below says that it resumed
    ends = [parse_feed_hold(m) for m in holds.msgs if not parse_feed_hold(m)[0]]
    assert all(until > since for _, since, until in ends), ends
    if s['feed_hold_messages'] == 2 * n_holds:   # every hold ended: the newest message is an end
        end = holds.wait(lambda ms: next((m for m in reversed(ms) if not parse_feed_hold(m)[0]), None),
                         REPLY_TIMEOUT, 'the end of the feed hold')
        held, since, until = parse_feed_hold(end)
        assert not held and until > since
    assert plant.lines('applying safe action brake') and plant.lines('resuming at'), plant.tail()


# ---------------------------------------------------------------------------------------------
# a stalled plant skips what it missed
# ---------------------------------------------------------------------------------------------

def test_stalled_plant_skips_missed_ticks_instead_of_replaying_them(launch: Launcher, ros: TestNode,
                                                                    tmp_path: Path) -> None:
    cmd_pub = ros.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    ready = []

    def respond(msg: JointState) -> None:
        if not ready:
            wait_until(lambda: cmd_pub.get_subscription_count() >= 1, START_TIMEOUT,
                       'the plant command match')
            ready.append(1)
        cmd_pub.publish(command_msg(stamp_ns(msg.header.stamp), np.zeros(2)))

    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS, on_message=respond)
    stats = tmp_path / 'plant.json'
    plant = launch.start('sim_plant', PLANT, *plant_args('realtime', 4.0, stats))
    states.wait_count(60, START_TIMEOUT, 'states before the stall')
    os.kill(plant.pid, signal.SIGSTOP)
    time.sleep(1.0)
    n0 = len(states)
    t_cont = time.monotonic()
    os.kill(plant.pid, signal.SIGCONT)
    states.wait_count(n0 + 1, REPLY_TIMEOUT, 'a state after the stall')
    time.sleep(0.2)
    with states.cond:
        after = [m for t, m in states.items if t_cont <= t <= t_cont + 0.2]
    # 200 ms at 200 Hz is 40 states; a replay of the missed second would be 200 more
    assert len(after) <= 80, f'{len(after)} states in the 200 ms after the stall: missed ticks replayed'
    stamps = [stamp_ns(m.header.stamp) for m in states.msgs]
    gap = max(np.diff(stamps))
    assert gap >= 150 * PERIOD_NS, \
        f'largest stamp gap {gap / 1e6:.1f} ms: the stall does not show in the stamps'
    assert plant.wait(REPLY_TIMEOUT) == 0, plant.tail()
    s = stats_of(stats)
    assert s['missed_ticks'] >= 150, s
    assert s['states'] + s['missed_ticks'] == 801, s   # every tick of 4 s was integrated once
    assert s['feed_holds'] >= 1, s                      # more than max_late_periods without a command


# ---------------------------------------------------------------------------------------------
# feed hold: a stopped controller, then resume without a torque spike
# ---------------------------------------------------------------------------------------------

def _feed_hold_run(launch: Launcher, ros: TestNode, tmp_path: Path) -> dict:
    """One stack run (real-time priority, as the runner runs it) with the controller SIGSTOPped
    for 1 s at 0.5 s into the motion, near peak speed."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    errs = ros.collect(JointState, TRACKING_ERROR_TOPIC, STATE_QOS)
    holds = ros.collect(DiagnosticArray, FEED_HOLD_TOPIC, FEED_HOLD_QOS)
    stats = tmp_path / 'plant.json'
    rt = ['-p', 'realtime_priority:=50']
    ready = ['-p', 'wait_for_ready:=[/computed_torque_controller/ready,/trajectory_publisher/ready]']
    plant = launch.start('sim_plant', PLANT, *plant_args('realtime', 4.5, stats, wait_for=2), *ready, *rt)
    traj = launch.start('trajectory_publisher', TRAJECTORY, '-p', 'case:=fast', '-p', 'announce_ready:=true',
                        '-p', f'stats_file:={tmp_path / "traj.json"}', '-p', 'realtime_priority:=30')
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1',
                       '-p', 'wait_for_tracking_subscribers:=1', '-p', 'announce_ready:=true',
                       '-p', 'controller.model_error.mass:=0.1', '-p', 'controller.model_error.com:=0.05',
                       '-p', f'stats_file:={tmp_path / "ctl.json"}', *rt)
    errs.wait_count(100, START_TIMEOUT, 'tracking errors: 0.5 s into the motion')
    os.kill(ctl.pid, signal.SIGSTOP)
    time.sleep(1.0)
    n_stop = len(errs)
    os.kill(ctl.pid, signal.SIGCONT)
    assert plant.wait(START_TIMEOUT) == 0, plant.tail()
    ctl.stop()
    traj.stop()
    return {'errs': errs.msgs, 'n_stop': n_stop, 'holds': holds.msgs, 'plant': stats_of(stats),
            'traj': stats_of(tmp_path / 'traj.json'), 'traj_proc': traj}


#: The offline run's peak |tau1| on this case (N m).
NOMINAL_PEAK_TAU1 = 200.0
#: After the release: the resume delay, the 0.5 s ramp and 0.2 s more, in 5 ms states.
RESUME_WINDOW = 150


def test_feed_hold_after_a_stopped_controller_resumes_without_a_spike(launch: Launcher, ros: TestNode,
                                                                      tmp_path: Path) -> None:
    """The resume is judged over its own window: from the release through the ramp. A command
    that comes late in that window for a reason of the machine's (seen on this VM: clusters of
    late commands from host stalls, which ring the loop at these gains anywhere in a run) makes
    the run say nothing of the resume, so it is repeated."""
    attempts = []
    for i in range(3):
        r = _feed_hold_run(launch, ros, tmp_path / f'try{i}')
        s, t = r['plant'], r['traj']
        assert s['feed_holds'] >= 1 and s['safe_steps'] >= 150, s
        assert t['feed_holds'] >= 1 and t['resumes'] >= 1 and t['resent'] > 0, t
        releases = [(u - a, a, u) for h, a, u in map(parse_feed_hold, r['holds']) if not h]
        _, since, until = max(releases)  # the stop's: other holds are the machine's (and retried)
        assert until - since >= 150 * PERIOD_NS, releases
        stamps = np.array([stamp_ns(m.header.stamp) for m in r['errs']])
        first = stamps[0]
        k_release = (until - first) // PERIOD_NS
        # a late command, or a step the plant took without its own answer (held, braked, missed tick)
        late = sorted(k for k in s['late_at_states'] + s['off_beat_steps_at']
                      if k_release < k <= k_release + RESUME_WINDOW)
        tau = np.array([m.effort for m in r['errs']])
        ks = (stamps - first) // PERIOD_NS
        window = tau[(ks >= k_release) & (ks <= k_release + RESUME_WINDOW)]
        attempts.append({'late_in_window': late, 'feed_holds': s['feed_holds'],
                         'peak_in_window': np.max(np.abs(window), axis=0).tolist() if len(window) else None})
        if s['feed_holds'] == 1 and len(r['holds']) == 2 and not late and len(window) > 100:
            break
    else:
        pytest.skip(f'no run with a quiet resume window: {attempts}')
    peak = np.max(np.abs(window), axis=0)
    assert peak[0] <= 1.1 * NOMINAL_PEAK_TAU1, (peak, attempts)
    assert r['traj_proc'].lines('trajectory time stands still') and r['traj_proc'].lines('trajectory resumes')
    # the motion finishes after the resume: the last tracking errors are small again
    assert np.max(np.abs([m.position for m in r['errs'][-50:]])) < 1e-2


# ---------------------------------------------------------------------------------------------
# real-time scheduling: applied, never spinning, and a clean fallback
# ---------------------------------------------------------------------------------------------

def _cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def test_real_time_controller_sleeps_while_idle(launch: Launcher) -> None:
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'realtime_priority:=50')
    line = ctl.wait_log('real-time', START_TIMEOUT)[0]
    if 'not permitted' in line:
        pytest.skip(f'real-time scheduling not permitted here: {line}')
    assert 'SCHED_FIFO priority 50' in line, line
    assert os.sched_getscheduler(ctl.pid) == os.SCHED_FIFO
    c0 = _cpu_seconds(ctl.pid)
    time.sleep(2.0)
    used = _cpu_seconds(ctl.pid) - c0
    assert used < 0.3, f'an idle real-time node used {used:.2f} s of CPU in 2 s: it spins'
    assert ctl.running()


@pytest.mark.root
@pytest.mark.skipif(os.geteuid() != 0 or not Path('/usr/bin/setpriv').exists(),
                    reason='needs root and setpriv')
def test_real_time_not_permitted_is_one_warning_and_the_node_runs(tmp_path: Path) -> None:
    log = tmp_path / 'ctl.log'
    cmd = ['setpriv', '--inh-caps=-sys_nice', '--bounding-set=-sys_nice', sys.executable, '-m', CONTROLLER,
           '--ros-args', '--params-file', str(CONFIG), '-p', 'realtime_priority:=50']
    with open(log, 'wb') as out:
        proc = subprocess.Popen(cmd, env=CHILD_ENV, cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, preexec_fn=lambda: __import__('resource').setrlimit(
                                    __import__('resource').RLIMIT_RTPRIO, (0, 0)))
    try:
        wait_until(lambda: 'real-time' in log.read_text(), START_TIMEOUT, 'the real-time line')
        time.sleep(0.5)
        text = log.read_text()
        lines = [ln for ln in text.splitlines() if 'real-time' in ln]
        assert len(lines) == 1 and 'WARN' in lines[0] and 'not permitted' in lines[0], text
        assert proc.poll() is None, text
        assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER
        assert 'Traceback' not in text
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(15)
    assert proc.returncode in CLEAN_EXITS


def test_invalid_realtime_priority_exits_2_naming_it(launch: Launcher) -> None:
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'realtime_priority:=120')
    assert ctl.wait(START_TIMEOUT) == 2
    assert ctl.lines('realtime_priority'), ctl.tail()


# ---------------------------------------------------------------------------------------------
# the runner's verdict
# ---------------------------------------------------------------------------------------------

def _user_env() -> dict[str, str]:
    """The environment of a user who set no domain: the runner takes a free one of its own."""
    return {**{k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}, 'PYTHONUNBUFFERED': '1'}


def _cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'robot_control.cli.main', *args], cwd=REPO,
                          capture_output=True,
                          text=True, timeout=timeout, env=_user_env())


def _run_with_a_paused_controller(*args: str, bag: Path) -> subprocess.CompletedProcess[str]:
    """A lockstep run whose controller is stopped (SIGSTOP) for 0.5 s once the bag fills: the
    plant times out and takes its safe action for the states it gets meanwhile, then the
    controller answers again. Deterministic under any load: the pause is wall time, and the
    states before and after it are tracked."""
    proc = subprocess.Popen([sys.executable, '-m', 'robot_control.cli.main', *args, '--bag', str(bag)],
                            cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_user_env())
    try:
        wait_until(lambda: any(f.stat().st_size > 20_000 for f in bag.glob('*.mcap')), 120, 'the bag to fill')
        pid = runner_children(proc.pid).get('computed_torque_controller')
        assert pid is not None, 'no controller process under the runner'
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.5)
        os.kill(pid, signal.SIGCONT)
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _paused_until_degraded(*args: str, bag: Path) -> subprocess.CompletedProcess[str]:
    """The pause is the test's own doing, in wall time: a run it missed (Q16: no safe step,
    verdict ok, in a 2001-step run at 270 steps/s) is run again, up to three times."""
    for attempt in range(3):
        r = _run_with_a_paused_controller(*args, bag=bag.with_name(f'{bag.name}_{attempt}'))
        if 'verdict: ok' not in r.stdout:
            break
    return r


def test_degraded_run_exits_3_with_one_line_and_allow_degraded_accepts_it(tmp_path: Path) -> None:
    """A controller that stops answering for 0.5 s mid-run: the plant steps those states in its
    safe action, which the offline reference does not. The summary says so, and the exit code
    says it too; --allow-degraded accepts the run."""
    # at 1 kHz the fast case is 2000 steps: the pause falls inside the run also when the test node sees
    # the bag fill late (at 200 Hz a loaded run had ended by then: no safe step, verdict ok)
    args = ['run', str(CONFIG), '--case', 'fast', '--mode', 'lockstep', '--command-timeout', '0.02',
            '--rate', '1000', '--no-compare']
    r = _paused_until_degraded(*args, bag=tmp_path / 'bag1')
    assert r.returncode == 3, r.stdout + r.stderr
    assert 'health: safe steps' in r.stdout and 'verdict: degraded' in r.stdout, r.stdout
    err = [ln for ln in r.stderr.splitlines()
           if ln.strip() and not ln.startswith('robot-control run: domain')]
    assert len(err) == 1 and 'degraded' in err[0] and '--allow-degraded' in err[0], r.stderr
    r2 = _paused_until_degraded(*args, '--allow-degraded', bag=tmp_path / 'bag2')
    assert r2.returncode == 0, r2.stdout + r2.stderr
    assert 'verdict: degraded' in r2.stdout
    # a 1 kHz bag: /tf at the recorder's tf_frequency (200 Hz), the first state of each 5 ms
    from rosbags.highlevel import AnyReader
    with AnyReader([sorted(tmp_path.glob('bag2_*'))[-1]]) as reader:
        def messages(topic: str) -> list:
            conns = [c for c in reader.connections if c.topic == topic]
            return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
        states = [stamp_ns(m.header.stamp) for m in messages(STATE_TOPIC)]
        tfs = [stamp_ns(m.transforms[0].header.stamp) for m in messages('/tf')]
    firsts = sorted({s // 5_000_000: s for s in sorted(states, reverse=True)}.values())
    assert len(states) > 1000 and tfs == firsts, (len(states), len(tfs), len(firsts))


def test_interrupted_run_says_whether_its_bag_was_finalised(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    # SIGINT as from a terminal: a shell that starts the suite in the background (`.ci/run &`)
    # leaves SIGINT ignored in its children, and Python then keeps it ignored
    proc = subprocess.Popen([sys.executable, '-m', 'robot_control.cli.main', 'run', str(CONFIG), '--case',
                             'slow',
                             '--mode', 'realtime', '--bag', str(bag)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_user_env(),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # interrupt mid-run: once the recorder has flushed some chunks of it
        wait_until(lambda: any(f.stat().st_size > 50_000 for f in bag.glob('*.mcap')), 120, 'the bag to fill')
        proc.send_signal(signal.SIGINT)
        # the runner's stop waits are bounded: 10 s a node, 30 s the recorder
        out, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out + err
    assert 'interrupted after' in err and 'finalised with' in err, err
    assert 'verdict' not in out, 'an interrupted run printed a normal summary'
    from robot_control.bag import BagReader
    with BagReader(bag) as reader:
        assert sum(1 for _ in reader.messages()) > 100

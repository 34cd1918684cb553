"""/diagnostics from every node of a real stack run, recorded in its bag."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from support.stack import CONFIG, REPO

from robot_control.bag import BagReader
from robot_control.results.analysis import _typestore

KEYS = {'/sim_plant': {'state_rate_hz', 'in_safe_action', 'safe_steps', 'command_latency_p99_us'},
        '/computed_torque_controller': {'command_rate_hz', 'compute_p99_us', 'saturations',
                                        'rejected_states'},
        '/trajectory_publisher': {'setpoint_rate_hz', 'feed_hold', 'rejected_goals'},
        '/bag_recorder': {'message_rate_hz', 'out_of_space', 'messages_total'}}


def test_every_node_reports_its_health_at_one_hertz_and_the_bag_has_it(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    r = subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'run', str(CONFIG), '--case', 'fast',
                        '--mode', 'realtime', '--allow-degraded', '--bag', str(bag)],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    store = _typestore()
    statuses: dict[str, list] = {}
    with BagReader(bag) as reader:
        assert reader.start_time_ns is not None and reader.end_time_ns is not None
        wall_s = (reader.end_time_ns - reader.start_time_ns) / 1e9
        for m in reader.messages():
            if m.topic == '/diagnostics':
                for st in store.deserialize_cdr(m.data, m.type_name).status:
                    statuses.setdefault(st.name, []).append(st)
    assert set(KEYS) <= set(statuses), sorted(statuses)
    for name, keys in KEYS.items():
        got = statuses[name]
        # 1 Hz over the bag's wall time, give or take the first and the last (whose period may
        # start before the recording or end after it; L22, beside two CPU hogs: one in 2.x s)
        assert len(got) >= max(1, int(wall_s) - 1), (name, len(got), wall_s)
        assert keys <= {kv.key for st in got for kv in st.values}, (name, [kv.key for kv in got[-1].values])
        for st in got:
            assert st.level in (0, 1, 2) and st.message and st.hardware_id == 'robot_control'
            if st.level == 0:
                assert st.message == 'ok'
            else:  # the message names the threshold that was crossed
                assert any(f'{kv.key} ' in st.message for kv in st.values), st.message
    stepping = [{kv.key: kv.value for kv in st.values} for st in statuses['/sim_plant']]
    rates = [float(v['state_rate_hz']) for v in stepping if v['stepping'] == 'True']
    assert rates and max(rates) > 100.0, stepping   # 200 Hz while stepping (a period may be partial)


def test_a_stalled_controller_turns_the_plants_diagnostics_to_error_and_back(tmp_path: Path) -> None:
    """Through the testing module: the controller paused 0.6 s (SIGSTOP) mid-run; the plant brakes,
    and its /diagnostics say so at ERROR, naming the threshold, then no longer once commands are back
    (OK, or WARN for timing on this VM without real-time priority)."""
    import signal
    import time

    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from robot_control.launch.runner import CLEAN_EXITS
    from robot_control.ros.diagnostics import DIAGNOSTICS_QOS
    from robot_control.testing import Stack
    # at the runner's real-time priority (SCHED_FIFO 50), as a realtime run beside other work would
    # be: without it, two CPU hogs alone kept every second over the ERROR threshold (L6)
    # 30 s, stopped once the plant has recovered: each wait below falls inside the run however late
    # the test node sees the statuses
    with Stack(CONFIG, case='fast', law='computed_torque', mode='realtime', realtime_priority=50,
               duration=30.0, hold=True, work_dir=tmp_path / 'w') as stack:
        diags = stack.node.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        stack.node.wait_matched(diags)
        stack.release()
        plant = lambda m: [st for a in m for st in a.status if st.name == '/sim_plant']  # noqa: E731
        diags.wait(lambda m: len(plant(m)) >= 2, 30.0, 'two plant statuses')
        ctl = stack.procs['computed_torque_controller']
        ctl.send_signal(signal.SIGSTOP)
        time.sleep(0.6)
        ctl.send_signal(signal.SIGCONT)
        def stall_error(st: DiagnosticStatus) -> bool:
            # the stall's: more safe steps in its second than the ERROR threshold (20); a load's
            # latency or on-time ERROR may come first and name a few safe steps at WARN
            v = {kv.key: kv.value for kv in st.values}
            return st.level == DiagnosticStatus.ERROR and int(v.get('safe_steps', '0')) > 20
        err = diags.wait(lambda m: next((st for st in plant(m) if stall_error(st)), None), 30.0,
                         'an ERROR from the plant')
        values = {kv.key: kv.value for kv in err.values}
        assert 'safe_steps' in err.message and int(values['safe_steps']) > 20, (err.message, values)
        assert 0.0 <= float(values['on_time_fraction']) < 0.95, values
        n = len(plant(diags.msgs))

        def recovered(st: DiagnosticStatus) -> bool:
            # a second of stepping whose safe steps are back under the ERROR threshold (20): on a busy
            # machine without real-time priority a late tick may still brake a step, or the latency
            # p99 (of the last second, not of the run) may be at ERROR on its own
            v = {kv.key: kv.value for kv in st.values}
            return v['stepping'] == 'True' and int(v['safe_steps']) <= 20
        diags.wait(lambda m: next((st for st in plant(m)[n:] if recovered(st)), None), 30.0,
                   'the plant with its safe steps under the ERROR threshold again')
        codes = stack.stop()
    assert all(c in CLEAN_EXITS for c in codes.values()), codes

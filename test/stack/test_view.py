"""`robot-control view` beside a realtime stack at 200 Hz, read by our own Foxglove WebSocket client.

One 4 s run serves three clients at once: one reads everything, one never reads (its socket backs
up), and the view must not notice the second. The rate target (>= 190 states/s) is a count over
the run's 4 s of plant time, not a wall-clock timing; bench/bench_view.py measures the stack's
on-time fraction with the view against without it.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from support.foxglove_client import URL_LINE, FoxgloveClient
from support.frames import tip_from_transforms

from robot_control.bag.msgdefs import message_definition
from robot_control.params.config import build_model, load_params, robot_description_text
from robot_control.testing import Stack

pytestmark = pytest.mark.stack

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config' / 'lecture_2r.yaml'
RUN_S = 4.0
SUBSCRIBED = ['/joint_states', '/tf', '/robot_description', '/tip_paths']


def _start_view(env: dict[str, str], stats: Path, *args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, '-m', 'robot_control.cli.main', 'view', '--port', '0',
                             '--stats-file', str(stats), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    found = URL_LINE.search(line)
    assert found, line + proc.stdout.read()
    return proc, found.group(1)


@pytest.fixture(scope='module')
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    work = tmp_path_factory.mktemp('view')
    with Stack(CONFIG, case='fast', law='computed_torque', mode='realtime', realtime_priority=0,
               duration=RUN_S, hold=True, work_dir=work / 'w') as stack:
        view, url = _start_view(stack.env, work / 'view.json')
        try:
            reader, stalled = FoxgloveClient(url), FoxgloveClient(url, read=False)
            for client in (reader, stalled):
                client.wait_channels(SUBSCRIBED + ['/desired_trajectory', '/diagnostics'])
                client.subscribe(SUBSCRIBED)
            # the plant's latched description reached us through the view: its readers have
            # matched the plant's writers (one participant's endpoints are matched together)
            end = time.monotonic() + 30.0
            while not reader.received('/robot_description'):
                assert time.monotonic() < end, 'no robot_description through the view in 30 s'
                time.sleep(0.05)
            time.sleep(0.2)
            stack.release()
            stack.wait_done()
            # the view may lag the run (a loaded machine): its tail until all came or none for 3 s
            sent, seen, since = stack.stats['sim_plant']['states'], -1, time.monotonic()
            while (n := len(reader.received('/joint_states'))) < sent and time.monotonic() - since < 3.0:
                if n != seen:
                    seen, since = n, time.monotonic()
                time.sleep(0.1)
            late = FoxgloveClient(url)   # joins after the run: still gets the description
            late.wait_channels(SUBSCRIBED)
            late.subscribe(['/robot_description'])
            end = time.monotonic() + 10.0
            while not late.received('/robot_description') and time.monotonic() < end:
                time.sleep(0.05)
            out = {'reader': {t: reader.received(t) for t in SUBSCRIBED}, 'channels': reader.channels,
                   'subprotocol': reader.ws.subprotocol, 'late': late.received('/robot_description'),
                   'plant': stack.stats['sim_plant']}
            for client in (reader, stalled, late):
                client.close()
        finally:
            view.terminate()
            rest = view.communicate(timeout=30)[0]
        out.update(view_code=view.returncode, view_log=rest,
                   view=json.loads((work / 'view.json').read_text()))
        yield out


def test_channels_are_the_stacks_topics_with_ros2msg_schemas(served: dict[str, Any]) -> None:
    assert served['subprotocol'] == 'foxglove.sdk.v1'   # foxglove.websocket.v1, renamed
    ch = served['channels']
    for topic, type_name in [('/joint_states', 'sensor_msgs/msg/JointState'),
                             ('/desired_trajectory', 'trajectory_msgs/msg/JointTrajectory'),
                             ('/effort_controller/commands', 'std_msgs/msg/Float64MultiArray'),
                             ('/computed_torque_controller/tracking_error', 'sensor_msgs/msg/JointState'),
                             ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
                             ('/trajectory_publisher/goal_status', 'diagnostic_msgs/msg/DiagnosticStatus'),
                             ('/tf', 'tf2_msgs/msg/TFMessage'),
                             ('/robot_description', 'std_msgs/msg/String')]:
        c = ch[topic]
        assert (c['encoding'], c['schemaEncoding'], c['schemaName']) == ('cdr', 'ros2msg', type_name)
        assert c['schema'] == message_definition(type_name)
    assert ch['/tip_paths']['schemaName'] == 'foxglove.SceneUpdate'


def test_every_state_and_its_transforms_reach_the_client(served: dict[str, Any]) -> None:
    states, tfs = served['reader']['/joint_states'], served['reader']['/tf']
    plant_states = served['plant']['states']
    share = len(states) / plant_states
    print(f'{len(states)} states, {len(tfs)} transform sets over {RUN_S:g} s of plant time '
          f'({len(states) / RUN_S:.1f}/s); the plant sent {plant_states}; view: {served["view"]}')
    # >= 190 of every 200 states the plant sent (issue 18's 190/s at 200 Hz): the plant itself, at
    # normal priority beside the suite's workers, may miss ticks (Q16: 725 in 4 s), which is not
    # the view's to judge; bench_view.py measures the rate at priority 50
    assert share >= 0.95 and len(tfs) >= 0.95 * plant_states, share
    # the view itself lost nothing, beside a client that never read
    assert served['view']['dropped'] == 0
    assert served['view']['forwarded']['/joint_states'] == plant_states
    assert served['view']['tf_sets'] == plant_states
    assert served['view']['scene_updates'] >= 1 and served['reader']['/tip_paths']
    assert served['view_code'] == 0, served['view_log']


def test_the_tip_frame_is_the_models_forward_kinematics(served: dict[str, Any]) -> None:
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    params = load_params(CONFIG)
    model = build_model(params)
    texts = [deserialize_message(raw, String).data for _, raw in served['reader']['/robot_description']]
    assert texts and set(texts) == {robot_description_text(params, model)}
    assert [deserialize_message(raw, String).data for _, raw in served['late']][:1] == texts[:1]
    by_stamp = {}
    for _, raw in served['reader']['/joint_states']:
        s = deserialize_message(raw, JointState)
        by_stamp[(s.header.stamp.sec, s.header.stamp.nanosec)] = np.array(s.position)
    worst, matched = 0.0, 0
    for _, raw in served['reader']['/tf']:
        tf = store.deserialize_cdr(raw, 'tf2_msgs/msg/TFMessage')
        stamp = tf.transforms[0].header.stamp
        q = by_stamp.get((stamp.sec, stamp.nanosec))
        if q is None:
            continue
        root, tip = tip_from_transforms(tf)
        assert root == 'base_link'
        worst = max(worst, float(np.max(np.abs(tip - model.tip_position(q)))))
        matched += 1
    assert matched >= 0.95 * served['plant']['states'] and worst <= 1e-9, (matched, worst)


@pytest.mark.parametrize('args, error', [
    (['--port', '70000'], '--port 70000: not a port'),
    (['--duration', '0'], '--duration 0: must be > 0'),
    (['--domain-id', '300'], 'domain id must be in 1..232'),
    ([], 'no domain: give --domain-id N'),
    (['--domain-id', '5', '--namespace', 'bad ns'], "--namespace 'bad ns': Invalid namespace"),
])
def test_bad_arguments_get_one_line_and_exit_2(args: list[str], error: str) -> None:
    out = subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'view', *args],
                         capture_output=True, text=True, timeout=60, env={'PATH': '/usr/bin:/bin'})
    assert out.returncode == 2 and error in out.stderr and len(out.stderr.strip().splitlines()) == 1, out

"""Issue 9 item 4 on real processes: no DDS Security here, so what keeps other participants out.

* An SROS2 environment (ROS_SECURITY_ENABLE=true, Enforce, a keystore with the node's enclave)
  makes a real node refuse to start: the shipped rmw_fastrtps was built without DDS Security.
* A plain rclpy publisher on another domain reaches nothing on the session's command topic,
  while one on the session's own domain, with no credential at all, reaches it: the private
  domain keeps other runs out, not a hostile local process.
* A node's receiving sockets on its domain's ports are on 127.0.0.1 only: nothing off this
  host can reach them (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the shipped profile).
"""
from __future__ import annotations

import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from support.stack import CHILD_ENV, CONFIG, PLANT, REPO, START_TIMEOUT, TestNode

from robot_control.ros import env as ros_env

COMMAND_TOPIC = '/effort_controller/commands'
COUNT = 50
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
RMW_NO_SECURITY = "This Fast DDS version doesn't have the security libraries"

# A bare rclpy publisher on the command topic (an intruder needs no more than this). argv:
# marker, whether to wait for a matched subscription. Sends COUNT messages [marker, i].
PEER = f'''
import sys, time
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
marker, wait_match = float(sys.argv[1]), sys.argv[2] == '1'
rclpy.init()
node = rclpy.create_node('intruder')
pub = node.create_publisher(Float64MultiArray, '{COMMAND_TOPIC}', QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE))
print('READY', flush=True)
deadline = time.monotonic() + {START_TIMEOUT}
while wait_match and pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.02)
for i in range({COUNT}):
    pub.publish(Float64MultiArray(data=[marker, float(i)]))
    time.sleep(0.02)
pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
print('matched', pub.get_subscription_count(), flush=True)
'''


def _peer(env: dict[str, str], marker: float, wait_match: bool) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, '-c', PEER, str(marker), '1' if wait_match else '0'], env=env,
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip() == 'READY', f'peer failed: {line}{proc.stdout.read()}'
    return proc


def _finish(proc: subprocess.Popen[str]) -> str:
    out, _ = proc.communicate(timeout=START_TIMEOUT)
    assert proc.returncode == 0, out
    return out


def _udp_sockets(pid: int) -> list[tuple[str, int]]:
    """(address, port) of the IPv4 UDP sockets that process ``pid`` holds."""
    inodes = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = fd.readlink().name
        except OSError:
            continue  # closed meanwhile
        if target.startswith('socket:['):
            inodes.add(target[8:-1])
    found = []
    with open('/proc/net/udp', encoding='ascii') as f:
        next(f)
        for line in f:
            fields = line.split()
            if fields[9] in inodes:
                addr, port = fields[1].split(':')
                found.append((socket.inet_ntoa(struct.pack('<I', int(addr, 16))), int(port, 16)))
    return found


def test_sros2_environment_makes_a_real_node_refuse_to_start(tmp_path: Path) -> None:
    # rcl only needs the enclave directory to exist; the rmw refuses before it reads a file
    # (its no-security branch), so an empty enclave shows it. A real keystore made with
    # openssl (CA, cert, signed governance and permissions) gave the same line.
    (tmp_path / 'keystore' / 'enclaves' / 'sim_plant').mkdir(parents=True)
    env = dict(CHILD_ENV, ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
               ROS_SECURITY_KEYSTORE=str(tmp_path / 'keystore'), ROS_SECURITY_ENCLAVE_OVERRIDE='/sim_plant')
    t0 = time.monotonic()
    run = subprocess.run([sys.executable, '-m', PLANT, '--ros-args', '--params-file', str(CONFIG)], env=env,
                         cwd=REPO, capture_output=True, text=True, timeout=START_TIMEOUT)
    out = run.stdout + run.stderr
    assert run.returncode != 0, f'the plant started under Enforce: DDS Security may work now\n{out}'
    assert RMW_NO_SECURITY in out, out
    print(f'plant refused in {time.monotonic() - t0:.2f} s, exit {run.returncode}')


def test_only_the_private_domain_reaches_the_command_topic(ros: TestNode) -> None:
    got = ros.collect(Float64MultiArray, COMMAND_TOPIC, QOS)
    other = ros_env.allocate_domain_id()
    try:
        stranger = _peer(ros_env.ros_environment(other), -1.0, wait_match=False)
        insider = _peer(CHILD_ENV, 1.0, wait_match=True)
        sockets = _udp_sockets(insider.pid)
        stranger_out, insider_out = _finish(stranger), _finish(insider)
    finally:
        ros_env.release_domain_id(other)
    got.wait(lambda m: sum(1 for x in m if x.data[0] == 1.0) >= COUNT, START_TIMEOUT,
             'the insider\'s commands')
    time.sleep(0.5)  # anything of the stranger's would have come by now
    markers = [x.data[0] for x in got.msgs]
    assert markers.count(-1.0) == 0 and 'matched 0' in stranger_out, stranger_out
    # The residual risk, stated by a test: no credential is needed on the same domain.
    assert markers.count(1.0) == COUNT and 'matched 1' in insider_out, insider_out
    # Receiving sockets on the domain's participant unicast ports (RTPS: PB + DG*d + 10 + 2*id,
    # +11; ids 0..31): loopback only. Send sockets on ephemeral ports may bind 0.0.0.0 (see
    # config/fastdds_profile.xml); this range stays below the ephemeral ones for every domain.
    start = 7400 + 250 * ros_env.validate_domain_id(CHILD_ENV['ROS_DOMAIN_ID']) + 10
    on_domain = [(a, p) for a, p in sockets if start <= p < start + 64]
    assert on_domain and all(a == '127.0.0.1' for a, _ in on_domain), sockets
    print(f'stranger (domain {other}): 0 of {COUNT}; insider: {markers.count(1.0)} of {COUNT}; '
          f'insider sockets {sorted(sockets)}')

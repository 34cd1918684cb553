"""spin.run's ending when a signal lands inside an rclpy call (a real rclpy process)."""
from __future__ import annotations

import subprocess
import sys

from support.stack import CHILD_ENV, REPO

# The adapter's loop does what a SIGINT in mid-deserialisation does: rclpy's handler has shut
# the context down, and pybind turns the KeyboardInterrupt into a TypeError.
NODE = '''
import sys
import rclpy
from robot_control.ros.spin import run

class Adapter:
    def __init__(self, node):
        self.node = node
    def spin(self, spinner):
        rclpy.shutdown()
        raise TypeError('Unable to convert function return value to a Python type! The signature was ...')
    def close(self):
        print('closed', flush=True)

sys.exit(run('shutdown_probe', Adapter, sys.argv))
'''


def test_a_type_error_from_a_call_the_shutdown_interrupted_ends_cleanly() -> None:
    r = subprocess.run([sys.executable, '-c', NODE], cwd=REPO, env=CHILD_ENV, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and 'closed' in r.stdout and 'Traceback' not in r.stderr, r.stdout + r.stderr

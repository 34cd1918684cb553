"""Shared test helpers, imported as modules (``from support.stack import Launcher``).

``stack``: node processes, the test process's rclpy node and the session's private loopback
domain; ``corpus``: the hostile bag corpus; ``oracle_2r``: a closed-form 2R model; ``talker``:
a stand-alone publisher process. The pytest fixtures that wrap them live in the conftest.py
files beside the tests (``setup.cfg`` puts ``test/`` on ``sys.path``).
"""

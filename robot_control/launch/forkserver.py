"""Node processes forked from one that has imported them already: a start-up in a tenth.

A node process spends most of its start-up importing numpy, rclpy and Pinocchio (about 0.5 s
of CPU each; docs/benchmarks.md). The fork server imports the nodes' modules once, never calls
rclpy.init (no DDS participant exists to be copied), and forks one child per request. The child
takes the requested argv, environment, working directory and standard streams, then runs the
node's module as ``__main__``, as ``python -m`` does. Each child is a process of its own, in its
own session, with its own pid: signals go to it directly. The server reaps it and reports its
exit code, which :class:`ForkedProcess` gives as ``subprocess.Popen`` does.

When the requesting process closes its end (or dies), the server sends SIGTERM to the nodes
still running and exits once they have. ``ROBOT_CONTROL_SPAWN=exec`` starts every node with
exec instead. See docs/architecture.md.
"""
from __future__ import annotations

import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Mapping, Sequence
from typing import Any

#: Environment variables read when a process starts or imports (the dynamic linker, Python,
#: the BLAS thread pools): requests that differ in them get a server of their own.
_STARTUP_PREFIXES = ('PYTHON', 'LD_', 'OPENBLAS', 'OMP_', 'MKL_', 'LTTNG')
_MAX_MESSAGE = 1 << 20
_TITLE_ROOM = 4096


class ForkServerError(RuntimeError):
    """The fork server could not start a node (it is gone, or the fork failed)."""


def _send(sock: socket.socket, msg: Mapping[str, Any], fds: Sequence[int] = ()) -> None:
    socket.send_fds(sock, [json.dumps(msg).encode()], list(fds))


class ForkedProcess:
    """A node forked by the server, with the part of ``subprocess.Popen`` the runner uses."""

    def __init__(self, server: ForkServer, pid: int, args: list[str]) -> None:
        self._server, self.pid, self.args = server, pid, args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self._server.exit_code(self.pid, 0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            self.returncode = self._server.exit_code(self.pid, timeout)
            if self.returncode is None:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The requesting side: starts the server process and asks it for nodes."""

    def __init__(self, env: Mapping[str, str], modules: Sequence[str]) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        # the modules in one argument (so that no node's module name is an argument of the server),
        # then room for the children's command lines (see _retitle)
        self.proc = subprocess.Popen([sys.executable, '-m', __name__, str(theirs.fileno()), ','.join(modules),
                                      ' ' * _TITLE_ROOM],
                                     pass_fds=(theirs.fileno(),), env=dict(env), stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, start_new_session=True)
        theirs.close()
        self._exits: dict[int, int] = {}
        self._lock = threading.Lock()
        self._gone = False

    def spawn(self, module: str, args: Sequence[str], env: Mapping[str, str], stdout: int,
              stderr: int, cwd: str | None = None) -> ForkedProcess:
        """Fork a node that runs ``module`` as __main__ with ``args``; its streams go to the fds."""
        with self._lock, open(os.devnull, 'rb') as stdin:
            try:
                _send(self._sock, {'module': module, 'args': list(args), 'env': dict(env),
                                   'cwd': cwd or os.getcwd()}, [stdin.fileno(), stdout, stderr])
            except OSError as exc:
                raise ForkServerError(f'the fork server is gone ({exc})') from None
            while True:
                msg = self._receive(None)
                if msg is None:
                    raise ForkServerError(f'the fork server exited ({self.proc.poll()})')
                if 'pid' in msg:
                    # a pid the kernel gave again: the exit filed under it was an earlier child's (its
                    # report always comes after this reply)
                    self._exits.pop(int(msg['pid']), None)
                    return ForkedProcess(self, int(msg['pid']), [sys.executable, '-m', module, *args])
                if 'error' in msg:
                    raise ForkServerError(str(msg['error']))

    def exit_code(self, pid: int, timeout: float | None) -> int | None:
        """The exit code of a child once the server has reaped it (None: not within ``timeout``)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._lock:
            while pid not in self._exits:
                if self._gone:  # the server was killed; its nodes got SIGTERM (their code is lost)
                    if _alive(pid):
                        time.sleep(0.02 if timeout is None else min(timeout, 0.02))
                        if deadline is None or time.monotonic() < deadline:
                            continue
                        return None
                    return self._exits.setdefault(pid, -signal.SIGTERM)
                left = 0.05 if deadline is None else min(max(deadline - time.monotonic(), 0.0), 0.05)
                self._receive(left)   # in slices: another thread may be waiting for another child
                if pid not in self._exits and deadline is not None and time.monotonic() >= deadline:
                    return None
            return self._exits[pid]

    def _receive(self, timeout: float | None) -> dict[str, Any] | None:
        """One message (exit reports are filed on the way); None on timeout or when gone."""
        if self._gone:
            return None
        self._sock.settimeout(timeout)
        try:  # peeked, filed, then taken: a Ctrl-C (KeyboardInterrupt) between them loses no report
            data = self._sock.recv(_MAX_MESSAGE, socket.MSG_PEEK)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError:
            data = b''
        if not data:
            self._gone = True
            return None
        msg: dict[str, Any] = json.loads(data)
        if 'exit' in msg:
            self._exits[int(msg['exit'])] = int(msg['code'])
        self._sock.settimeout(None)
        self._sock.recv(_MAX_MESSAGE)
        return msg

    def close(self) -> None:
        """Let the server end (it stops any node still running), and reap it."""
        self._sock.close()
        try:
            self.proc.wait(30.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_servers: dict[tuple[str, ...], ForkServer] = {}
_servers_lock = threading.Lock()


def server_for(env: Mapping[str, str], modules: Sequence[str]) -> ForkServer:
    """This process's fork server for ``env`` (one per set of start-up variables), started once."""
    key = (sys.executable, *sorted(f'{k}={v}' for k, v in env.items() if k.startswith(_STARTUP_PREFIXES)))
    with _servers_lock:
        server = _servers.get(key)
        if server is None or server._gone or server.proc.poll() is not None:
            server = _servers[key] = ForkServer(env, modules)
        return server


def enabled(env: Mapping[str, str]) -> bool:
    return env.get('ROBOT_CONTROL_SPAWN', os.environ.get('ROBOT_CONTROL_SPAWN', 'fork')) != 'exec'


# --- the server process ----------------------------------------------------------------------

def _serve(sock: socket.socket) -> tuple[dict[str, Any], list[int]] | None:
    """Fork a child per request and report each exit; returns (request, fds) in a child only."""
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ, None)
    children: dict[int, int] = {}   # pidfd -> pid
    listening = True
    while listening or children:
        for key, _ in sel.select():
            if key.data is None:
                try:
                    data, fds, _, _ = socket.recv_fds(sock, _MAX_MESSAGE, 3)
                except OSError:
                    data, fds = b'', []
                if not data:  # the requester closed its end, or died: no node outlives it
                    listening = False
                    sel.unregister(sock)
                    for pid in children.values():
                        _signal(pid, signal.SIGTERM)
                    continue
                request = json.loads(data)
                try:
                    pid = os.fork()
                except OSError as exc:
                    _reply(sock, {'error': f'fork: {exc}'})
                    continue
                if pid == 0:
                    sel.close()
                    for pidfd in children:
                        os.close(pidfd)
                    sock.close()
                    return request, fds
                for fd in fds:
                    os.close(fd)
                pidfd = os.pidfd_open(pid)
                children[pidfd] = pid
                sel.register(pidfd, selectors.EVENT_READ, pid)
                _reply(sock, {'pid': pid})
            else:
                _, status = os.waitpid(key.data, 0)
                sel.unregister(key.fd)
                os.close(key.fd)
                del children[key.fd]
                _reply(sock, {'exit': key.data, 'code': os.waitstatus_to_exitcode(status)})
    return None


def _reply(sock: socket.socket, msg: Mapping[str, Any]) -> None:
    try:
        _send(sock, msg)
    except OSError:
        pass  # the requester is gone; its nodes get SIGTERM when the server sees the end


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def _become(request: Mapping[str, Any], fds: Sequence[int]) -> None:
    """In the child: take the request's streams, place and environment, then run the node."""
    import ctypes
    import runpy
    for target, fd in zip((0, 1, 2), fds, strict=True):
        os.dup2(fd, target)
    for fd in set(fds) - {0, 1, 2}:
        os.close(fd)
    os.setsid()
    try:  # SIGTERM should the server die (it stops its nodes when the requester does)
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    os.chdir(request['cwd'])
    os.environ.clear()
    os.environ.update(request['env'])
    module = request['module']
    _retitle(module, [sys.executable, '-m', module, *request['args']])
    sys.argv = [module, *request['args']]
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, set())  # a signal sent meanwhile comes now
        signal.pthread_sigmask(signal.SIG_SETMASK, set())  # (raised by here)
    except KeyboardInterrupt:
        print(f'[INFO] [{module}]: interrupted during start-up', file=sys.stderr)
        sys.exit(130)
    code: int | str | None = 0
    try:
        runpy.run_module(module, run_name='__main__', alter_sys=True)
    except SystemExit as exc:
        code = exc.code
    except KeyboardInterrupt:  # as Python ends on one: the traceback, then killed by SIGINT
        traceback.print_exc()
        code = -signal.SIGINT
    except BaseException:  # noqa: BLE001 - as Python ends on an uncaught exception
        traceback.print_exc()
        code = 1
    _leave(code)


def _leave(code: int | str | None) -> None:
    """End the child as the interpreter would (atexit, flushed streams), but without tearing
    down the modules it inherited: that would write to every page it shares with the server
    (multiprocessing's fork children end the same way)."""
    import atexit
    atexit._run_exitfuncs()
    if isinstance(code, str):
        print(code, file=sys.stderr)
        code = 1
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    if code is not None and code < 0:
        signal.signal(-code, signal.SIG_DFL)
        os.kill(os.getpid(), -code)
    os._exit(code or 0)


def _retitle(module: str, cmd: Sequence[str]) -> None:
    """Show the child as the command it stands for (``ps``, ``pgrep -f``, /proc/PID/cmdline), as
    setproctitle does: written over the server's own argv (room padded for it), and the name."""
    import ctypes
    try:
        name = module.rpartition('.')[2][:15].encode()
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(15, name)  # PR_SET_NAME
        fields = open('/proc/self/stat', 'rb').read().rsplit(b')', 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (fields 48, 49)
        title = b'\0'.join(os.fsencode(c) for c in cmd)[:end - start - 1]
        with open('/proc/self/mem', 'r+b', buffering=0) as mem:
            mem.seek(start)
            mem.write(title + b'\0' * (end - start - len(title)))
    except (OSError, ValueError, AttributeError):
        pass  # a title is for people; the node runs the same without it


def main(argv: Sequence[str]) -> None:
    import importlib
    # until a child unblocks them: a signal sent to a child just after its fork waits for it,
    # and a terminal's Ctrl-C (the server has its own session anyway) never ends the server
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    sock = socket.socket(fileno=int(argv[0]))
    for module in argv[1].split(','):
        importlib.import_module(module)
        del sys.modules[module]  # what it imports stays; runpy runs the module itself afresh
    got = _serve(sock)
    if got is not None:
        _become(*got)


if __name__ == '__main__':
    main(sys.argv[1:])

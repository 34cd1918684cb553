"""An exclusive claim on a bag directory for the length of a run.

Two runs given the same ``--bag`` would both find it absent and start their nodes; the second
recorder would then fail after start-up. :class:`BagLock` takes an ``flock`` on
``<parent>/.<name>.lock`` before anything starts, so the second run is refused at once, in one
line that names the holder. The kernel drops the lock when its process dies (no stale locks), and
the lock file is removed when the run ends.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

from .writer import BagError


class BagLock:
    """``flock`` on ``<parent>/.<name>.lock``; :meth:`acquire` raises :class:`BagError` if held."""

    def __init__(self, bag: str | Path) -> None:
        self.bag = Path(bag)
        self.path = self.bag.parent / f'.{self.bag.name}.lock'
        self.fd: int | None = None

    def acquire(self) -> BagLock:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors='replace').strip() or '?'
                os.close(fd)
                raise BagError(f'{self.bag} is being written by another run (pid {holder})') from None
            try:   # the holder before us may have removed the file after we opened it: lock the new one
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            self.path.unlink(missing_ok=True)   # while we hold it: a waiting run then locks a new file
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> BagLock:
        return self if self.fd is not None else self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

"""Reading and running the README's bash blocks, for test/stack/test_readme.py."""
from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
README = REPO / 'README.md'


def bash_blocks() -> list[list[str]]:
    """The README's ```bash blocks, as lists of command lines (comments and blanks dropped)."""
    blocks = re.findall(r'```bash\n(.*?)```', README.read_text(), flags=re.S)
    return [[ln for ln in b.splitlines() if ln.strip() and not ln.lstrip().startswith('#')] for b in blocks]


def commands_block() -> tuple[list[str], list[str]]:
    """The README's second block, split: its offline studies (no ROS processes) and the rest,
    each in the README's order."""
    block = bash_blocks()[1]
    offline = [ln for ln in block if 'robot-control study ' in ln]
    return offline, [ln for ln in block if ln not in offline]


def run_lines(lines: list[str], clone: Path, domain: int | None = None) -> None:
    """Each line as written (a ROS_DOMAIN_ID in it made the test's own), in order; exit 0, or 3
    where the line says it exits 3 if degraded."""
    for line in lines:
        done = shell(line if domain is None else as_run(line, domain), clone, base_env())
        allowed = (0, 3) if 'exit 3 if degraded' in line else (0,)
        assert done.returncode in allowed, (line, done.returncode, done.stdout[-1500:], done.stderr[-1500:])


def make_clone(d: Path) -> Path:
    """A scratch folder that links the repository's top-level entries, as a clone has them.

    Its `.venv` is the repository's own, so the README's `bash .ci/setup` must find it current:
    a reinstall from the scratch folder would point the venv's scripts at it."""
    import hashlib
    sums = ''.join(hashlib.sha256((REPO / f).read_bytes()).hexdigest() + f'  {f}\n'
                   for f in ('requirements.txt', 'setup.py', 'setup.cfg'))   # as .ci/setup's stamp
    want = hashlib.sha256(sums.encode()).hexdigest()
    stamp = REPO / '.venv' / '.requirements.sha'
    assert stamp.is_file() and stamp.read_text().strip() == want, \
        'the venv is older than requirements.txt/setup.py/setup.cfg: run `bash .ci/setup` first'
    for entry in REPO.iterdir():
        if entry.name not in ('.git', 'out', 'runs'):
            (d / entry.name).symlink_to(entry)
    return d


def as_run(line: str, domain: int) -> str:
    return re.sub(r'ROS_DOMAIN_ID=\d+', f'ROS_DOMAIN_ID={domain}', line)


def shell(line: str, cwd: Path, env: dict[str, str],
          timeout: float = 200) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['bash', '-c', line], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def base_env() -> dict[str, str]:
    """The user's shell: no ROS variables of ours, so each command shows what it needs."""
    ours = ('ROS_', 'FASTRTPS_', 'FASTDDS_', 'RMW_')
    return {k: v for k, v in os.environ.items() if not k.startswith(ours)}



def wait_for(line: str, cwd: Path, env: dict[str, str], needle: str, timeout: float = 30) -> str:
    deadline = time.monotonic() + timeout
    while True:
        done = shell(line, cwd, env, timeout=timeout)
        if done.returncode == 0 and needle in done.stdout:
            return done.stdout
        assert time.monotonic() < deadline, (line, done.returncode, done.stdout, done.stderr)
        time.sleep(0.5)

"""ROS 2 environment for robot_control processes: loopback-only DDS on a private domain.

Pure standard library on purpose (no rclpy import): launchers, tests and benchmarks use it to
build the environment of child processes *before* anything touches DDS. This machine forbids
multicast on its network interface, so:

* every DDS process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private,
  non-zero ``ROS_DOMAIN_ID`` (:func:`require_loopback`, called by every node's ``main()``);
* each run gets its own domain id from :func:`allocate_domain_id`;
* child processes get a complete environment from :func:`ros_environment`.

Networking is opt-in (``ROBOT_CONTROL_ALLOW_NETWORK=1``, the runner's ``--allow-network``):
see :func:`require_loopback`, :func:`ros_environment` and docs/safety.md (loopback by default,
networking across machines).
"""
from __future__ import annotations

import errno
import fcntl
import ipaddress
import os
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path

#: in a node's stats file, a counter's companion key: 1 while its publish is under way
#: (`spin.publish_counted`); the runner, which has no rclpy, reads it
IN_FLIGHT = '_in_flight'

__all__ = [
    'IN_FLIGHT',
    'DOMAIN_LOCK_DIR',
    'DOMAIN_ID_RANGE',
    'allocate_domain_id',
    'release_domain_id',
    'domain_in_use',
    'ros_environment',
    'ros_library_dirs',
    'profile_path',
    'require_loopback',
    'check_loopback',
    'ALLOW_NETWORK_VAR',
    'network_allowed',
    'network_warning',
    'interface_addresses',
    'ignored_settings',
    'remove_stale_shm_segments',
    'PROCESS_VARS',
    'use_environment',
]

#: Lock files of the domain ids taken by runs on this machine (one ``<id>.lock`` each).
DOMAIN_LOCK_DIR = Path('/tmp/robot_control_domains')
#: Domain ids handed out.  0 is the ROS default (shared with any stray process) and ids above
#: 101 make Fast DDS ports collide with Linux's ephemeral port range (32768+).
DOMAIN_ID_RANGE = range(1, 102)

#: One line per log record, no ANSI colours: logs of child processes stay greppable.
CONSOLE_OUTPUT_FORMAT = '[{severity}] [{time}] [{name}]: {message}'

# The PyPI ROS wheels' ``ros_wheels_bootstrapper`` ``.pth`` re-executes Python with
# LD_LIBRARY_PATH extended and this flag set, unless it is set already. Tested here: a child that
# inherits the flag but not a matching LD_LIBRARY_PATH fails at ``import rclpy``
# (``librcl_action.so: cannot open shared object file``), whereas a child without the flag
# re-bootstraps itself from *its own* sys.prefix (the execve keeps the pid, costs ~10 ms). So
# ros_environment always drops the flag (any Python child, whatever venv it runs from,
# bootstraps correctly) and also puts this venv's library directories in LD_LIBRARY_PATH (so
# non-Python children such as the ``fastdds`` tool find the libraries too).
_BOOTSTRAP_FLAG = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'
# Variables that would widen discovery beyond this host, or conflict with the range we set.
_DROPPED_VARS = ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER',
                 'ROS_SUPER_CLIENT', 'FASTDDS_ENVIRONMENT_FILE')

#: Set to 1 (or true/yes/on) in a node's environment to let it discover beyond this host.
ALLOW_NETWORK_VAR = 'ROBOT_CONTROL_ALLOW_NETWORK'
#: The shipped profiles: loopback-only UDP (the default) and UDP on every interface (opt-in).
LOOPBACK_PROFILE = 'fastdds_profile.xml'
NETWORK_PROFILE = 'fastdds_profile_network.xml'

# domain id -> open lock file (the flock lives as long as the file stays open).
_held_locks: dict[int, object] = {}
#: domain id -> when (time.monotonic()) this process released it
_released: dict[int, float] = {}
#: A domain this process released is taken again only after this (s), unless no other is free:
#: a participant that knew a peer there (a test node, a stack's last node) may go on sending to
#: it until the peer's lease expires (seen: a two-host test's sniffer caught a packet to the
#: domain the test before had just released)
DOMAIN_COOLDOWN_S = 30.0

# RTPS well-known ports (RTPS 2.x spec 9.6.1.1): PB + DG * domain_id; every participant of a
# domain binds a UDP port within [PB + DG * d, PB + DG * (d + 1)).
_PORT_BASE = 7400
_DOMAIN_GAIN = 250


def _domain_ports(domain_id: int) -> range:
    start = _PORT_BASE + _DOMAIN_GAIN * domain_id
    return range(start, start + _DOMAIN_GAIN)


def _bound_udp_ports() -> set[int]:
    """Local UDP ports bound on this machine (any address), read from /proc/net/udp{,6}."""
    ports: set[int] = set()
    for name in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            with open(name, encoding='ascii') as f:
                next(f, None)  # header
                for line in f:
                    fields = line.split()
                    if len(fields) > 1 and ':' in fields[1]:
                        ports.add(int(fields[1].rsplit(':', 1)[1], 16))
        except OSError:
            continue
    return ports


def domain_in_use(domain_id: int, bound_ports: set[int] | None = None) -> bool:
    """True if some process on this machine has a UDP socket in the domain's RTPS port range.

    Passive (reads /proc, binds nothing), so it also sees DDS processes that do not use the lock
    files, e.g. a developer's ``ros2`` shell on that domain.
    """
    ports = _bound_udp_ports() if bound_ports is None else bound_ports
    rng = _domain_ports(domain_id)
    return any(p in rng for p in ports)


def allocate_domain_id(lock_dir: Path | str | None = None) -> int:
    """Return a domain id (1..101) that no other run on this machine is using, and hold it.

    Scheme: for candidate ids, starting at a pid-derived offset so that concurrent runs start
    apart, take an exclusive non-blocking ``fcntl.flock`` on ``/tmp/robot_control_domains/<id>.lock``
    and skip ids whose RTPS port range already has a bound UDP socket (:func:`domain_in_use`).
    The lock is held by *this* process until :func:`release_domain_id` or process exit (the
    kernel drops flocks when the file closes, so a crashed run never leaks its id).  Child
    processes do not inherit it (``subprocess`` closes fds), so allocate in the process that
    owns the run (test session, launcher, benchmark driver).

    Raises RuntimeError when every id is taken.
    """
    directory = Path(lock_dir) if lock_dir is not None else DOMAIN_LOCK_DIR
    directory.mkdir(parents=True, exist_ok=True)
    try:
        os.chmod(directory, 0o1777)  # shared by every user's runs, like /tmp
    except OSError:
        pass
    ids = list(DOMAIN_ID_RANGE)
    start = os.getpid() % len(ids)
    bound = _bound_udp_ports()
    now = time.monotonic()
    cooling = sorted((t, d) for d, t in _released.items() if now - t < DOMAIN_COOLDOWN_S)
    recent = {d for _, d in cooling}
    order = [d for d in ids[start:] + ids[:start] if d not in recent] + [d for _, d in cooling]
    # first pass: not one another process released within the cooldown (its lock file says when)
    for fresh_only in (True, False):
        for domain_id in order:
            if domain_id in _held_locks or domain_in_use(domain_id, bound):
                continue
            path = directory / f'{domain_id}.lock'
            try:
                f = open(path, 'a+', encoding='ascii')
            except OSError:
                continue
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                f.close()
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    continue
                raise
            f.seek(0)
            if fresh_only and _released_recently(f.read()):
                f.close()   # (closing drops the lock)
                continue
            f.seek(0)
            f.truncate()
            f.write(f'{os.getpid()}\n')
            f.flush()
            _held_locks[domain_id] = f
            return domain_id
    raise RuntimeError(
        f'no free ROS domain id in {DOMAIN_ID_RANGE.start}..{DOMAIN_ID_RANGE.stop - 1} '
        f'(locks under {directory})')


def _released_recently(text: str) -> bool:
    """A lock file's text says its domain was released within DOMAIN_COOLDOWN_S (wall clock)."""
    try:
        return text.startswith('released ') and time.time() - float(text.split()[1]) < DOMAIN_COOLDOWN_S
    except (IndexError, ValueError):
        return False


def release_domain_id(domain_id: int) -> None:
    """Give back an id taken by :func:`allocate_domain_id` in this process (no-op otherwise).
    The lock file then says when, so that other processes let it cool down too."""
    f = _held_locks.pop(domain_id, None)
    if f is not None:
        _released[domain_id] = time.monotonic()
        try:
            f.seek(0)
            f.truncate()
            f.write(f'released {time.time():.3f}\n')
            f.flush()
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        finally:
            f.close()


def profile_path(name: str = LOOPBACK_PROFILE) -> Path:
    """Path of ``config/<name>`` (default ``fastdds_profile.xml``), from the source tree or an
    installed prefix (params.config.package_config_file); FileNotFoundError if none has it."""
    from robot_control.params.files import package_config_file
    return package_config_file(name)


def use_profile_by_default(env: dict[str, str] | os._Environ[str] | None = None) -> str | None:
    """Point Fast DDS at the project's profile unless the user chose one; returns the path set.

    A node started by hand, as the README says, then discovers and is discovered as fast as
    one the runner starts (without the profile, discovery of it is unreliable). Call before
    rclpy.init: Fast DDS reads it then.
    A node allowed on the network (``ROBOT_CONTROL_ALLOW_NETWORK=1``) whose settings go beyond
    loopback gets the network profile (the loopback one listens on 127.0.0.1 only).
    """
    env = os.environ if env is None else env
    if env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return None
    name = NETWORK_PROFILE if network_allowed(env) and _beyond_host(env) else LOOPBACK_PROFILE
    try:
        path = str(profile_path(name))
    except FileNotFoundError:
        return None
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = path
    return path


def ros_library_dirs(prefix: str | os.PathLike | None = None) -> list[str]:
    """The directories the wheels' bootstrapper puts in LD_LIBRARY_PATH, in a stable order."""
    root = Path(prefix if prefix is not None else sys.prefix)
    site = root / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages'
    dirs = [str(root / 'lib')]
    if site.is_dir():
        dirs += sorted(str(p.resolve()) for p in site.glob('ros_*.libs') if p.is_dir())
    return dirs


def _prepend_path(value: str | None, entries: list[str]) -> str:
    old = [p for p in (value or '').split(os.pathsep) if p]
    return os.pathsep.join(entries + [p for p in old if p not in entries])


#: What rcl and Fast DDS read from a process's own environment at rclpy.init.
PROCESS_VARS = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'RMW_IMPLEMENTATION', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                'FASTDDS_DEFAULT_PROFILES_FILE', 'AMENT_PREFIX_PATH', 'RCUTILS_COLORIZED_OUTPUT',
                'RCUTILS_CONSOLE_OUTPUT_FORMAT')


def use_environment(env: Mapping[str, str]) -> None:
    """Give this process the DDS settings of ``env`` (a :func:`ros_environment`) before its
    ``rclpy.init``: what widens discovery goes unless ``env`` keeps it (``--allow-network``'s
    peers), and what rcl and Fast DDS read is set. ``ROS_DOMAIN_ID`` is the caller's to set."""
    for var in _DROPPED_VARS:
        if var in env:
            os.environ[var] = env[var]
        else:
            os.environ.pop(var, None)
    for var in PROCESS_VARS:
        os.environ[var] = env[var]


def ros_environment(domain_id: int, base: Mapping[str, str] | None = None,
                    allow_network: bool = False) -> dict[str, str]:
    """A complete environment for a child process that uses ROS 2 / DDS.

    ``base`` defaults to ``os.environ``; it is copied, never modified.  Sets loopback-only
    discovery on ``domain_id``, Fast DDS with the shipped profile, ``AMENT_PREFIX_PATH`` with
    ``sys.prefix`` (so ament_index finds the interface packages of the venv), unbuffered output
    and one-line, colourless rcutils logs.  Drops variables that widen discovery
    (``ROS_LOCALHOST_ONLY``, ``ROS_STATIC_PEERS``, ``ROS_DISCOVERY_SERVER``, ...) and the wheels'
    bootstrap flag (see ``_BOOTSTRAP_FLAG``).

    ``allow_network=True`` (the runner's ``--allow-network``) keeps the user's
    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (unset: SUBNET, ROS's default) and ``ROS_STATIC_PEERS``,
    accepts domain 0, sets ``ROBOT_CONTROL_ALLOW_NETWORK=1`` so the nodes accept it, and, unless
    the user chose a profile or the result is loopback-only anyway, uses the network profile
    (UDPv4 on every interface, no shared memory).
    """
    domain_id = _validate_domain_id(domain_id, allow_zero=allow_network)
    env = {str(k): str(v) for k, v in (os.environ if base is None else base).items()}
    keep = {}
    if allow_network:
        keep = {k: env[k] for k in ('ROS_STATIC_PEERS',) if env.get(k, '').strip()}
        keep['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                        '').strip() or 'SUBNET'
        user_profile = env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or env.get('FASTDDS_DEFAULT_PROFILES_FILE')
    for var in _DROPPED_VARS + (_BOOTSTRAP_FLAG, ALLOW_NETWORK_VAR):
        env.pop(var, None)
    profile = str(profile_path())
    env.update({
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_DOMAIN_ID': str(domain_id),
        'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        'FASTRTPS_DEFAULT_PROFILES_FILE': profile,  # read by Fast DDS 2.x (the wheel's 2.14)
        'FASTDDS_DEFAULT_PROFILES_FILE': profile,   # name used by Fast DDS 3.x
        'AMENT_PREFIX_PATH': _prepend_path(env.get('AMENT_PREFIX_PATH'), [sys.prefix]),
        'LD_LIBRARY_PATH': _prepend_path(env.get('LD_LIBRARY_PATH'), ros_library_dirs()),
        'PYTHONUNBUFFERED': '1',
        'RCUTILS_COLORIZED_OUTPUT': '0',
        'RCUTILS_CONSOLE_OUTPUT_FORMAT': CONSOLE_OUTPUT_FORMAT,
    })
    if allow_network:
        env.update(keep)
        env[ALLOW_NETWORK_VAR] = '1'
        if user_profile:
            profile = user_profile
        elif _beyond_host(env):
            profile = str(profile_path(NETWORK_PROFILE))
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = env['FASTDDS_DEFAULT_PROFILES_FILE'] = profile
    return env


def validate_domain_id(domain_id: object, allow_zero: bool = False) -> int:
    """The domain id as an int in 1..232 (0 too with ``allow_zero``), or ValueError (0 is the
    shared default)."""
    return _validate_domain_id(domain_id, allow_zero)


def _validate_domain_id(domain_id: object, allow_zero: bool = False) -> int:
    try:
        value = int(str(domain_id).strip())
    except ValueError:
        raise ValueError(f'ROS domain id must be an integer, got {domain_id!r}') from None
    if value == 0 and allow_zero:
        return value
    if not 1 <= value <= 232:
        raise ValueError(f'ROS domain id must be in 1..232 (0 is the shared default; '
                         f'--allow-network / {ALLOW_NETWORK_VAR}=1 accept it), got {value}')
    return value


def _is_loopback_peer(peer: str) -> bool:
    host = peer.strip()
    if host.lower() == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _beyond_host(env: Mapping[str, str]) -> bool:
    """True if ``env`` asks DDS to discover beyond this host (range or static peers)."""
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip() != 'LOCALHOST':
        return True
    peers = [p for p in env.get('ROS_STATIC_PEERS', '').split(';') if p.strip()]
    return any(not _is_loopback_peer(p) for p in peers)


def check_loopback(env: Mapping[str, str] | None = None) -> list[str]:
    """Problems that make ``env`` (default ``os.environ``) unfit for DDS here; [] if none."""
    env = os.environ if env is None else env
    problems = []
    rng = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '')
    if rng != 'LOCALHOST':
        problems.append(f'ROS_AUTOMATIC_DISCOVERY_RANGE is {rng!r}, must be LOCALHOST')
    dom = env.get('ROS_DOMAIN_ID', '').strip()
    if not dom:
        problems.append('ROS_DOMAIN_ID is not set (the default, 0, is not allowed)')
    else:
        try:
            _validate_domain_id(dom)
        except ValueError as exc:
            problems.append(f'ROS_DOMAIN_ID={dom!r}: {exc}')
    peers = [p for p in env.get('ROS_STATIC_PEERS', '').split(';') if p.strip()]
    wide = [p for p in peers if not _is_loopback_peer(p)]
    if wide:
        problems.append(f'ROS_STATIC_PEERS has non-loopback peers: {";".join(wide)}')
    if env.get('ROS_DISCOVERY_SERVER', '').strip():
        problems.append('ROS_DISCOVERY_SERVER is set; only loopback automatic discovery is allowed')
    return problems


def network_allowed(env: Mapping[str, str] | None = None) -> bool:
    """True if ``env`` (default ``os.environ``) opts in to discovery beyond this host."""
    env = os.environ if env is None else env
    return env.get(ALLOW_NETWORK_VAR, '').strip().lower() in ('1', 'true', 'yes', 'on')


def interface_addresses() -> list[tuple[str, str]]:
    """(name, IPv4 address or 'no IPv4') of every interface this process's network namespace has."""
    import socket
    import struct
    out = []
    try:
        names = [n for _, n in socket.if_nameindex()]
    except OSError:
        return out
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for name in names:
            try:  # SIOCGIFADDR
                req = struct.pack('256s', name.encode()[:15])
                addr = socket.inet_ntoa(fcntl.ioctl(s.fileno(), 0x8915, req)[20:24])
            except OSError:
                addr = 'no IPv4'
            out.append((name, addr))
    return out


def _network_problems(env: Mapping[str, str]) -> list[str]:
    """What stays refused with the network allowed: malformed values and discovery servers."""
    problems = []
    rng = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip()
    if rng and rng not in ('LOCALHOST', 'SUBNET', 'SYSTEM_DEFAULT', 'OFF'):
        problems.append(f'ROS_AUTOMATIC_DISCOVERY_RANGE is {rng!r}, expected LOCALHOST, SUBNET, '
                        'SYSTEM_DEFAULT or OFF')
    dom = env.get('ROS_DOMAIN_ID', '').strip()
    if dom:
        try:
            _validate_domain_id(dom, allow_zero=True)
        except ValueError as exc:
            problems.append(f'ROS_DOMAIN_ID={dom!r}: {exc}')
    if env.get('ROS_DISCOVERY_SERVER', '').strip():
        problems.append('ROS_DISCOVERY_SERVER is set; robot_control supports automatic discovery '
                        'and ROS_STATIC_PEERS only')
    return problems


def ignored_settings(env: Mapping[str, str] | None = None) -> list[str]:
    """The user's settings that would widen discovery and that a loopback-only run overrides,
    as ``NAME=value`` (for the one line that says so); [] if none."""
    env = os.environ if env is None else env
    out = []
    rng = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip()
    if rng and rng != 'LOCALHOST':
        out.append(f'ROS_AUTOMATIC_DISCOVERY_RANGE={rng}')
    peers = [p.strip() for p in env.get('ROS_STATIC_PEERS', '').split(';') if p.strip()]
    if any(not _is_loopback_peer(p) for p in peers):
        out.append(f'ROS_STATIC_PEERS={";".join(peers)}')
    for var in ('ROS_DISCOVERY_SERVER', 'ROS_LOCALHOST_ONLY'):
        if env.get(var, '').strip() and not (var == 'ROS_LOCALHOST_ONLY' and env[var].strip() == '1'):
            out.append(f'{var}={env[var].strip()}')
    return out


def network_warning(env: Mapping[str, str] | None = None) -> str:
    """The one line a process allowed on the network says: range, domain, peers, interfaces."""
    env = os.environ if env is None else env
    rng = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip() or 'SUBNET (unset: the ROS default)'
    dom = env.get('ROS_DOMAIN_ID', '').strip() or '0 (unset)'
    if dom.split()[0] == '0':
        dom += ', the shared default domain'
    peers = ';'.join(p.strip() for p in env.get('ROS_STATIC_PEERS', '').split(';') if p.strip()) or 'none'
    ifaces = ', '.join(f'{n} {a}' for n, a in interface_addresses()) or 'unknown'
    return (f'[WARN] robot_control: network discovery allowed ({ALLOW_NETWORK_VAR}=1): range {rng}, '
            f'domain {dom}, static peers {peers}; interfaces {ifaces}; no DDS security: whoever '
            f'reaches these interfaces on this domain can command the arm')


def require_loopback(env: Mapping[str, str] | None = None,
                     warn: Callable[[str], None] | None = None) -> str | None:
    """Raise RuntimeError unless ``env`` (default: this process's) is loopback-only on a private
    domain.  Every node's ``main()`` calls this before ``rclpy.init``.

    With ``ROBOT_CONTROL_ALLOW_NETWORK=1`` in ``env`` a wider setting (SUBNET, static peers,
    domain 0) is accepted: then the one warning line of :func:`network_warning` goes to ``warn``
    (default: stderr) and is returned.  Returns None when ``env`` is loopback-only."""
    env = os.environ if env is None else env
    problems = check_loopback(env)
    if not problems:
        return None
    if network_allowed(env):
        hard = _network_problems(env)
        if hard:
            raise RuntimeError('refusing to start DDS: ' + '; '.join(hard))
        line = network_warning(env)
        (warn or (lambda m: print(m, file=sys.stderr, flush=True)))(line)
        return line
    raise RuntimeError(
        'refusing to start DDS: ' + '; '.join(problems) + '. Set e.g. '
        '`export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=57` '
        '(any id in 1..101 not used by another run), or, to use the network on purpose, '
        f'{ALLOW_NETWORK_VAR}=1 (robot-control run --allow-network).')


def remove_stale_shm_segments(min_age_s: float = 60.0, shm_dir: Path = Path('/dev/shm')) -> int:
    """Remove the Fast DDS shared-memory segments of processes that are gone; returns how many.

    Fast DDS's own rule (``fastdds shm clean``): a segment ``fastrtps_<16 hex>`` has a lock file
    ``<segment>_el`` that its process holds flock-ed while it lives. A process killed by SIGKILL
    leaves both behind. Only files older than ``min_age_s`` go: a participant that is being
    created holds its lock within milliseconds. Ports (``fastrtps_port*``) are shared and stay.
    """
    removed = 0
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return 0
    now = time.time()
    for name in names:
        if not (name.startswith('fastrtps_') and name.endswith('_el') and len(name) == 28):
            continue
        lock, segment = shm_dir / name, shm_dir / name[:-3]
        try:
            if now - lock.lstat().st_mtime < min_age_s:
                continue
            fd = os.open(lock, os.O_WRONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue  # held: its process lives
        else:
            for path in (segment, lock):
                try:
                    path.unlink()
                except OSError:
                    pass
            removed += 1
        finally:
            os.close(fd)
    return removed

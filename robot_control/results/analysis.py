"""Tracking metrics from a simulation result or from a recorded bag (no rclpy: CDR is
decoded with the pure-Python `rosbags` type store)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robot_control.core.model import RobotModel
from robot_control.core.pairing import feed_hold_stamps, label_stamp
from robot_control.core.simulate import SimResult
from robot_control.core.stats import percentile_summary

__all__ = ['RunData', 'load_run', 'load_plant_states', 'PlantStates',
           'excluded_text', 'tracking_summary', 'timing_summary', 'sim_run_data',
           'percentile_summary',
           'align_on_trajectory_time', 'saturated_rows', 'intervals']

STATE = '/joint_states'
COMMAND = '/effort_controller/commands'
ERROR = '/computed_torque_controller/tracking_error'
SETPOINT = '/desired_trajectory'
# the names relative to a stack's namespace (a bag of `--namespace arm1` holds /arm1/joint_states)
STATE_NAME, COMMAND_NAME, ERROR_NAME = 'joint_states', 'effort_controller/commands', 'tracking_error'
#: a plant.mode servo run's commands: the servo's position references (`tau` then holds them)
POSITION_COMMAND_NAME = 'position_controller/commands'
SETPOINT_NAME, FEED_HOLD_NAME = 'desired_trajectory', 'feed_hold'


def _stack_topic(topics: Any, name: str) -> str:
    """The one topic of the bag that is `name` in some namespace (root first), or `/name`."""
    if '/' + name in topics:
        return '/' + name
    found = sorted(t for t in topics if t.endswith('/' + name))
    if len(found) > 1:
        raise ValueError(f'the bag holds {len(found)} stacks ({", ".join(found)}); load one namespace\'s bag')
    return found[0] if found else '/' + name


@dataclass
class RunData:
    """One run as arrays, aligned on the controller's steps (row k = state k)."""

    t: np.ndarray                 # s, from the first step
    q: np.ndarray
    qd: np.ndarray
    q_d: np.ndarray
    tau: np.ndarray               # command for state k (servo runs: the position reference theta*)
    joints: list[str]
    tip: np.ndarray | None = None
    tip_d: np.ndarray | None = None
    counts: dict[str, int] = field(default_factory=dict)
    state_log_ns: np.ndarray | None = None
    command_log_ns: np.ndarray | None = None
    state_stamp_ns: np.ndarray | None = None
    label: str = ''
    #: Messages of the bag that could not be read (corrupt chunks), and in how many chunks;
    #: ``skipped_at_least``: some chunk's count is unknown, so this is a lower bound.
    skipped_messages: int = 0
    unreadable_chunks: int = 0
    skipped_at_least: bool = False
    #: Trajectory time 0: the stamp of the first setpoint (the trajectory publisher starts its
    #: grid at the first state it sees), None if the bag holds no setpoint.
    setpoint_t0_ns: int | None = None
    #: The plant's safe-action intervals (feed holds), as state stamps (since, until or None: open).
    feed_holds_ns: list[tuple[int, int | None]] = field(default_factory=list)
    #: The same intervals on the axis of `t` (seconds), and the effort limits the commands
    #: were clipped at; set for the report's figures (None or [] when unknown).
    safe_intervals: list[tuple[float, float]] = field(default_factory=list)
    effort_limits: np.ndarray | None = None
    #: What `tau` holds: 'effort' (N m) or 'reference' (a servo run's theta*, rad).
    command_kind: str = 'effort'
    #: What `t` is: 'run' (from the first recorded step) or 'trajectory' (trajectory time).
    time_axis: str = 'run'
    #: States of the bag that are not the plant's, excluded (`counts` holds the rest):
    #: 'duplicate_stamp' (a stamp seen before; the first is kept) and 'malformed' (the joint
    #: set is not the model's, or the arrays do not match it).
    excluded_states: dict[str, int] = field(default_factory=lambda: {'duplicate_stamp': 0, 'malformed': 0})
    #: The controllers whose ~/tracking_error the rows come from (a bag of a switch holds several),
    #: and for each row the index of the one that answered it.
    controllers: list[str] = field(default_factory=list)
    row_controller: np.ndarray | None = None


def excluded_text(excluded: dict[str, int]) -> str:
    """'1 duplicate stamp, 0 malformed'."""
    return f"{excluded.get('duplicate_stamp', 0)} duplicate stamp, {excluded.get('malformed', 0)} malformed"


def _state_fault(msg: Any, joints: list[str] | None) -> str:
    """'malformed' when a JointState is not one of the arm's: names not the joint set (the
    model's, else the first state's), or positions/velocities of another length; else ''."""
    names = list(msg.name)
    n = len(names)
    if joints is not None and sorted(names) != sorted(joints):
        return 'malformed'
    if len(set(names)) != n or len(msg.position) != n or len(msg.velocity) != n:
        return 'malformed'
    return ''


class _Types:
    """rosbags' Jazzy message types, each registered when a bag first names it: building the
    whole store took 0.09 s of every run's ending, the few types a run holds 3 ms."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore
        from rosbags.typesys.stores import ros2_jazzy
        self._defs: dict[str, Any] = ros2_jazzy.FIELDDEFS
        self._store = get_typestore(Stores.EMPTY)

    def deserialize_cdr(self, data: bytes | memoryview, type_name: str) -> Any:
        if type_name not in self._store.fielddefs and type_name in self._defs:
            needed: dict[str, Any] = {}
            self._closure(type_name, needed)
            self._store.register(needed)
        return self._store.deserialize_cdr(data, type_name)

    def _closure(self, item: Any, needed: dict[str, Any]) -> None:
        """Add the type named ``item`` (or every type a field definition names) and its fields'."""
        if isinstance(item, str):
            if item in self._defs and item not in needed and item not in self._store.fielddefs:
                needed[item] = self._defs[item]
                self._closure(self._defs[item], needed)
        elif isinstance(item, (tuple, list)):
            for part in item:
                self._closure(part, needed)


def _typestore() -> _Types:
    return _Types()


@dataclass(frozen=True)
class PlantStates:
    """The plant's states of a bag in stamp order, in the model's joint order; effort[k] is the
    torque the plant applied over the step that led to state k (sim_plant's JointState.effort)."""

    stamp_ns: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray


def load_plant_states(path: str | Path, model: RobotModel) -> PlantStates:
    """The states of the plant's joint_states topic: those with the model's joints and an effort
    per joint, the first of each stamp. ValueError (one line) when the bag holds none such."""
    from robot_control.bag import BagReader
    store = _typestore()
    joints = list(model.joint_names)
    rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    other = no_effort = 0
    with BagReader(path) as bag:
        topic = _stack_topic(bag.topics, STATE_NAME)
        if topic not in bag.topics:
            raise ValueError(f'{path}: no {STATE_NAME} topic; not a robot_control run?')
        for m in bag.messages(topics=[topic]):
            msg = store.deserialize_cdr(m.data, m.type_name)
            if _state_fault(msg, None) or sorted(msg.name) != sorted(joints):
                other += 1
                continue
            if len(msg.effort) != len(joints):
                no_effort += 1
                continue
            ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            order = [list(msg.name).index(j) for j in joints]
            rows.setdefault(ns, tuple(np.asarray(getattr(msg, f), float)[order]
                                      for f in ('position', 'velocity', 'effort')))
    if not rows:
        if other:
            raise ValueError(f'{path}: its {other} states name other joints than the model\'s '
                             f'({", ".join(joints)}): a bag of another robot?')
        if no_effort:
            raise ValueError(f'{path}: its {no_effort} states carry no efforts (identify needs the applied '
                             'torque)')
        raise ValueError(f'{path}: no states on {topic}')
    ns = np.array(sorted(rows))
    return PlantStates(ns, *(np.array([rows[k][i] for k in ns]) for i in range(3)))


def load_run(path: str | Path, model: RobotModel | None = None, label: str = '') -> RunData:
    """Arrays of a stack run from its bag. Tip positions need the (true) model."""
    from robot_control.bag import BagReader
    store = _typestore()
    states: dict[int, tuple[np.ndarray, np.ndarray, int]] = {}
    errors: list[tuple[int, np.ndarray, np.ndarray, int]] = []
    commands: list[tuple[np.ndarray, int]] = []
    command_by_stamp: dict[int, int] = {}   # state stamp -> log time of the first command that answers it
    counts: dict[str, int] = {}
    joints: list[str] = []
    setpoint_t0: int | None = None
    holds: list[tuple[int, int | None]] = []
    excluded = {'duplicate_stamp': 0, 'malformed': 0}
    # the bag names no publisher: the plant's states are those with the arm's joints, the first
    # of each stamp (a second one, from another publisher, is counted and never overwrites it)
    model_joints = list(model.joint_names) if model is not None else None
    with BagReader(path) as bag:
        STATE, COMMAND, SETPOINT, HOLD = (_stack_topic(bag.topics, t) for t in (
            STATE_NAME, COMMAND_NAME, SETPOINT_NAME, FEED_HOLD_NAME))
        # every controller's ~/tracking_error in the stack's namespace: /<ns>/<controller>/tracking_error
        space = STATE[:-len(STATE_NAME) - 1]
        ctl_of = {t: t[len(space) + 1:-len(ERROR_NAME) - 1] for t in bag.topics
                  if t.startswith(space + '/') and t.endswith('/' + ERROR_NAME)}
        ctl_of = {t: c for t, c in ctl_of.items() if c and '/' not in c}
        controllers = sorted(ctl_of.values())
        error_index = {t: controllers.index(c) for t, c in ctl_of.items()}
        kind = 'effort'
        if COMMAND not in bag.topics:   # a servo run: its commands are position references
            COMMAND = _stack_topic(bag.topics, POSITION_COMMAND_NAME)
            kind = 'reference' if COMMAND in bag.topics else kind
        for m in bag.messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
            if m.topic == SETPOINT and setpoint_t0 is None:  # only the first: 100k setpoints cost time
                msg = store.deserialize_cdr(m.data, m.type_name)
                first = msg.points[0].time_from_start if msg.points else None   # the first point's time
                setpoint_t0 = (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                               + (first.sec * 1_000_000_000 + first.nanosec if first else 0))
            elif m.topic == HOLD:
                try:
                    held, since, until = feed_hold_stamps(store.deserialize_cdr(m.data, m.type_name))
                except ValueError:
                    continue   # the trajectory publisher refuses it too
                holds = [h for h in holds if h[0] != since] + [(since, None if held else until)]
            elif m.topic == STATE:
                msg = store.deserialize_cdr(m.data, m.type_name)
                ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                fault = _state_fault(msg, model_joints or joints or None) or (
                    'duplicate_stamp' if ns in states else '')
                if fault:
                    excluded[fault] += 1
                    counts[m.topic] -= 1
                    continue
                order = [list(msg.name).index(j) for j in joints] if joints else list(range(len(msg.name)))
                states[ns] = (np.asarray(msg.position, float)[order],
                              np.asarray(msg.velocity, float)[order], m.log_time_ns)
                joints = joints or list(msg.name)
            elif m.topic in error_index:
                msg = store.deserialize_cdr(m.data, m.type_name)
                ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                errors.append((ns, np.asarray(msg.position, float), np.asarray(msg.effort, float),
                               error_index[m.topic]))
            elif m.topic == COMMAND:
                msg = store.deserialize_cdr(m.data, m.type_name)
                commands.append((np.asarray(msg.data, float), m.log_time_ns))
                stamp = label_stamp(msg.layout.dim[0].label) if len(msg.layout.dim) else None
                if stamp is not None:
                    command_by_stamp.setdefault(stamp, m.log_time_ns)
        skipped = (bag.lost_messages, bag.unreadable_chunks, bag.lost_unknown)
    if not errors:
        raise ValueError(f'{path}: no tracking error messages ({ERROR_NAME}); not a robot_control run?')
    first_error: dict[int, tuple[int, np.ndarray, np.ndarray, int]] = {}
    for row in errors:   # one answer per state: a second one for a stamp is not a row of its own
        first_error.setdefault(row[0], row)
    # in stamp order: with several controllers, each one's messages come in a stream of their own
    rows = [first_error[ns] for ns in sorted(first_error) if ns in states]
    if not rows:
        raise ValueError(f'{path}: no tracking error matches a recorded state stamp')
    ns0 = rows[0][0]
    stamps = np.array([r[0] for r in rows])
    q = np.array([states[r[0]][0] for r in rows])
    qd = np.array([states[r[0]][1] for r in rows])
    e = np.array([r[1] for r in rows])
    tau = np.array([r[2] for r in rows])
    q_d = q + e
    tip = tip_d = None
    if model is not None and model.has_tip:
        tip = np.array([model.tip_position(x) for x in q])
        tip_d = np.array([model.tip_position(x) for x in q_d])
    if command_by_stamp:  # paired commands: each one names its state
        cmd_log = np.array([command_by_stamp.get(r[0], np.iinfo(np.int64).max) for r in rows])
    else:  # older bags: commands are published in the same order as tracking errors
        cmd_log = np.array([c[1] for c in commands[:len(errors)]]) if commands else None
    state_log = np.array([states[r[0]][2] for r in rows])
    return RunData((stamps - ns0) / 1e9, q, qd, q_d, tau, joints, tip, tip_d, counts,
                   state_log, cmd_log, stamps, label or Path(path).name, *skipped,
                   setpoint_t0_ns=setpoint_t0, feed_holds_ns=sorted(holds), command_kind=kind,
                   excluded_states=excluded, controllers=controllers,
                   row_controller=np.array([r[3] for r in rows]))


def align_on_trajectory_time(run: RunData, start_delay: float = 0.0, period_s: float = 0.005) -> RunData:
    """`run` with `t` in trajectory time: 0 where the motion starts, negative during the
    trajectory publisher's start hold (`start_delay`), and its feed holds in the same time.

    The origin is the first setpoint's stamp (the first state the trajectory publisher saw),
    so a lockstep run (sim time from 0) and a realtime one (wall-clock stamps, a start hold
    or a first state the recorder missed) share one axis. Feed holds stop trajectory time
    on the stack; here they keep the stamps' time and are marked (`safe_intervals`) instead,
    so no step is drawn on top of another.
    """
    if run.state_stamp_ns is None or not len(run.state_stamp_ns):
        return run
    t0 = run.setpoint_t0_ns if run.setpoint_t0_ns is not None else int(run.state_stamp_ns[0])
    last = int(run.state_stamp_ns[-1]) + int(round(period_s * 1e9))

    def at(ns: int) -> float:
        return (ns - t0) / 1e9 - start_delay
    run.t = (run.state_stamp_ns - t0) / 1e9 - start_delay
    run.safe_intervals = [(at(a), at(b if b is not None else last)) for a, b in run.feed_holds_ns]
    run.time_axis = 'trajectory'
    return run


def saturated_rows(tau: np.ndarray, limits: np.ndarray | None) -> np.ndarray:
    """Rows whose command is at an effort limit (the law clips to the limit exactly)."""
    if limits is None or not np.any(np.isfinite(limits)):
        return np.zeros(len(tau), dtype=bool)
    return np.any(np.abs(tau) >= np.asarray(limits, dtype=float) * (1.0 - 1e-12), axis=1)


def intervals(t: np.ndarray, mask: np.ndarray, period_s: float) -> list[tuple[float, float]]:
    """The spans [t_first, t_last + period) of consecutive True rows."""
    out: list[tuple[float, float]] = []
    idx = np.flatnonzero(mask)
    if not len(idx):
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for a, b in zip(np.r_[0, breaks + 1], np.r_[breaks, len(idx) - 1], strict=True):
        out.append((float(t[idx[a]]), float(t[idx[b]]) + period_s))
    return out


def sim_run_data(result: SimResult, joints: list[str], label: str = '') -> RunData:
    return RunData(result.t, result.q, result.qd, result.q_d, result.tau, joints, result.tip, result.tip_d,
                   label=label)


def tracking_summary(run: RunData) -> dict[str, Any]:
    """max |e_q| (overall and per joint), RMS, tip x/y error, peak and RMS torque."""
    e = run.q_d - run.q
    out: dict[str, Any] = {
        'steps': int(len(run.t)),
        'max_joint_error': float(np.max(np.abs(e))),
        'max_joint_error_per_joint': np.max(np.abs(e), axis=0).tolist(),
        'rms_joint_error_per_joint': np.sqrt(np.mean(e**2, axis=0)).tolist(),
        'peak_torque': np.max(np.abs(run.tau), axis=0).tolist(),
        'rms_torque': np.sqrt(np.mean(run.tau**2, axis=0)).tolist(),
    }
    if run.tip is not None and run.tip_d is not None:
        et = run.tip_d - run.tip
        out['max_tip_error'] = float(np.max(np.linalg.norm(et, axis=1)))
        out['max_tip_error_x'] = float(np.max(np.abs(et[:, 0])))
        out['max_tip_error_y'] = float(np.max(np.abs(et[:, 1])))
    return out


def timing_summary(run: RunData, period_s: float) -> dict[str, Any]:
    """State period jitter, state-to-command latency, and commands that beat the next state."""
    out: dict[str, Any] = {}
    if run.state_log_ns is not None and len(run.state_log_ns) > 2:
        periods = np.diff(run.state_log_ns) / 1e9
        jitter = np.abs(periods - period_s)
        out['period_jitter_s'] = percentile_summary(jitter)
    if run.state_log_ns is not None and run.command_log_ns is not None and len(run.command_log_ns):
        n = min(len(run.state_log_ns), len(run.command_log_ns))
        lat = (run.command_log_ns[:n] - run.state_log_ns[:n]) / 1e9
        out['state_to_command_latency_s'] = percentile_summary(lat)
        if n > 1:
            on_time = run.command_log_ns[:n - 1] < run.state_log_ns[1:n]
            out['on_time_fraction'] = float(np.mean(on_time))
    return out



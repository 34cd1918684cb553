"""The stack's parameters: one declarative schema, used to declare the nodes' ROS parameters
(nodes/params.py: description, FloatingPointRange/IntegerRange) and to check params files
offline (the runner, before it starts a process).

Written as generate_parameter_library's YAML is (ros2_controllers): per parameter a `type`,
`default_value` (absent: required or optional, the config builders decide), `description`
and `validation`, plus `nodes`: the stack nodes that read it. Validators, all inclusive
unless named otherwise: `bounds<>: [lo, hi]`, `gt<>: [lo]` (exclusive), `lt<>: [hi]`
(exclusive), `one_of<>: [[...]]`, and for arrays `element_bounds<>: [lo, hi]` and
`element_gt<>: [lo]`. Every double is finite. `type: mapping` is a nested section whose keys
are free (the robot's joints, the trajectory's cases): its builder reads it.

A key is unknown when no node of the stack declares it for the node(s) the params file
gives it to; that is an error with a "did you mean" hint.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from robot_control.params.config import flatten, load_params
from robot_control.core.validation import ConfigError

__all__ = ['Spec', 'SCHEMA', 'STACK_NODES', 'ROS_BUILTIN', 'spec', 'names_for', 'check_value', 'check_flat',
           'check_robot_section', 'check_params', 'section_nodes', 'check_params_file']

STACK_NODES = ('sim_plant', 'computed_torque_controller', 'trajectory_publisher', 'bag_recorder')

_SCHEMA_YAML = """
_nodes:  # anchors only
  - &plant sim_plant
  - &ctl computed_torque_controller
  - &traj trajectory_publisher
  - &rec bag_recorder
case: {type: string, default_value: '', nodes: [*plant, *traj],
  description: 'Trajectory case from trajectory.cases (empty: trajectory.duration)'}
robot: {type: mapping, nodes: [*plant, *ctl, *traj],
  description: 'The robot model: a YAML chain (joints, gravity, tip, payload, one mapping per joint) or a URDF'}
robot_description: {type: string, nodes: [*plant, *ctl, *traj], description: 'URDF text of the robot'}
trajectory:
  kind: {type: string, nodes: [*plant, *traj], description: 'joint or cartesian via points',
    validation: {one_of<>: [[joint, cartesian]]}}
  ik: {type: string, default_value: dls, nodes: [*plant, *traj], description: 'IK for cartesian via points',
    validation: {one_of<>: [[planar_2r, dls]]}}
  elbow: {type: int, default_value: 1, nodes: [*plant, *traj], description: 'Branch of the planar 2R IK',
    validation: {one_of<>: [[-1, 1]]}}
  task_axes: {type: int_array, default_value: [0, 1, 2], nodes: [*plant, *ctl, *traj],
    description: 'Tip axes (0 x, 1 y, 2 z) of the cartesian task', validation: {element_bounds<>: [0, 2]}}
  points: {type: double_array, nodes: [*plant, *traj], description: 'Via points, flattened (rad, deg or m)',
    validation: {element_bounds<>: [-1.0e4, 1.0e4]}}
  time_scaling: {type: string, default_value: cubic, nodes: [*plant, *traj], description: 'Time scaling per segment',
    validation: {one_of<>: [[cubic, quintic]]}}
  duration: {type: double, nodes: [*plant, *traj], description: 'Total duration (s) without a case',
    validation: {gt<>: [0.0], bounds<>: [0.0, 1.0e7]}}
  cases: {type: mapping, nodes: [*plant, *traj], description: 'Case name -> total duration (s), or -> a mapping
      of trajectory keys for that case (duration required; kind, points, ik_seed, ... override trajectory.*)',
    validation: {gt<>: [0.0], bounds<>: [0.0, 1.0e7]}}
  units: {type: string, default_value: rad, nodes: [*plant, *traj], description: 'Joint via point units',
    validation: {one_of<>: [[rad, deg]]}}
  segment_durations: {type: double_array, nodes: [*plant, *traj],
    description: 'Relative segment durations (scaled to the total)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e7]}}
  ik_seed: {type: double_array, nodes: [*plant, *traj], description: 'Damped least-squares IK start (rad)',
    validation: {element_bounds<>: [-1.0e3, 1.0e3]}}
controller:
  law: {type: string, nodes: [*ctl, *traj], description: 'Control law',
    validation: {one_of<>: [[pd, pd_gravity, computed_torque, feedforward, cartesian_computed_torque,
                             reference_shaping, reference_shaping_model, servo_plain, servo_pd_equivalent,
                             servo_model_based]]}}
  natural_frequency: {type: double_array, nodes: [*ctl, *traj], description: 'Per joint (rad/s): Kp = w^2',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e4]}}
  damping_ratio: {type: double_array, nodes: [*ctl, *traj], description: 'Per joint: Kv = 2 zeta w',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 100.0]}}
  kp: {type: double_array, nodes: [*ctl, *traj], description: 'Per joint position gains (instead of w, zeta)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e9]}}
  kv: {type: double_array, nodes: [*ctl, *traj], description: 'Per joint velocity gains',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e6]}}
  joint_inertia: {type: double_array, nodes: [*ctl, *traj], description: 'Per joint (kg m^2): the inertia the
      gains are designed at; laws with alpha = I (pd, pd_gravity, reference_shaping*) use Kp J and Kv J',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e6]}}
  task_natural_frequency: {type: double_array, nodes: [*ctl, *traj], description: 'Per task axis (rad/s)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e4]}}
  task_damping_ratio: {type: double_array, nodes: [*ctl, *traj], description: 'Per task axis',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 100.0]}}
  model_error:
    mass: {type: double, default_value: 0.0, nodes: [*ctl, *traj], description: 'Mass error of the model (fraction)',
      validation: {gt<>: [-1.0], lt<>: [1.0]}}
    com: {type: double, default_value: 0.0, nodes: [*ctl, *traj], description: 'CG error of the model (fraction)',
      validation: {gt<>: [-1.0], lt<>: [1.0]}}
    sign: {type: double, default_value: 1.0, nodes: [*ctl, *traj], description: 'Sign of every error',
      validation: {one_of<>: [[-1.0, 1.0]]}}
    seed: {type: int, nodes: [*ctl, *traj], description: 'Draw a sign per body from this seed',
      validation: {bounds<>: [0, 2147483647]}}
servo:  # the servo hardware of plant.mode servo (robot_control/core/servo.py); the servo_* laws shape its reference
  kp: {type: double_array, nodes: [*plant, *ctl, *traj], description: 'Per joint: the legacy servo position gain
      (V/rad), V = Kp (theta* - theta) - Kv thetadot', validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e6]}}
  kv: {type: double_array, nodes: [*plant, *ctl, *traj], description: 'Per joint: its velocity gain (V s/rad)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e6]}}
  motor_constant: {type: double_array, nodes: [*plant, *ctl, *traj],
    description: 'Per joint: DC motor torque constant Kt (N m/A, = back-EMF constant V s/rad)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 100.0]}}
  resistance: {type: double_array, nodes: [*plant, *ctl, *traj], description: 'Per joint: armature resistance (ohm)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e4]}}
  gear_ratio: {type: double_array, nodes: [*plant, *ctl, *traj],
    description: 'Per joint: gear reduction N (motor turns per joint turn)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e5]}}
  rotor_inertia: {type: double_array, nodes: [*plant, *ctl, *traj],
    description: 'Per joint: rotor inertia at the motor (kg m^2); the joint sees N^2 J_m',
    validation: {element_bounds<>: [0.0, 1.0]}}
  backlash: {type: double_array, nodes: [*plant, *ctl, *traj],
    description: 'Per joint: gear backlash at the joint (rad), a dead zone on the position error; 0: none',
    validation: {element_bounds<>: [0.0, 0.5]}}
  voltage_limit: {type: double_array, nodes: [*plant, *ctl, *traj], description: 'Per joint: amplifier limit (V)',
    validation: {element_gt<>: [0.0], element_bounds<>: [0.0, 1.0e4]}}
plant:
  mode: {type: string, default_value: effort, nodes: [*plant, *ctl, *traj],
    description: 'effort: commands are joint efforts (effort_controller/commands); servo: position references
      (position_controller/commands) to the servo hardware (servo.*) inside the plant',
    validation: {one_of<>: [[effort, servo]]}}
  timing: {type: string, default_value: realtime, nodes: [*plant],
    description: 'realtime (wall-clock timer) or lockstep (waits for each command)',
    validation: {one_of<>: [[realtime, lockstep]]}}
  rate_hz: {type: double, default_value: 200.0, nodes: [*plant, *traj],
    description: 'Integration and publishing rate (Hz)', validation: {bounds<>: [1.0, 10000.0]}}
  substeps: {type: int, default_value: 10, nodes: [*plant], description: 'RK4 substeps per period',
    validation: {bounds<>: [1, 1000]}}
  duration: {type: double, default_value: 0.0, nodes: [*plant],
    description: 'Stop after this many seconds of simulated time (0: run until stopped)',
    validation: {bounds<>: [0.0, 1.0e7]}}
  command_timeout: {type: double, default_value: 0.05, nodes: [*plant],
    description: 'Lockstep: seconds (wall) to wait for a command before the safe action',
    validation: {gt<>: [0.0], bounds<>: [0.0, 3600.0]}}
  max_late_periods: {type: int, default_value: 3, nodes: [*plant],
    description: 'Realtime: apply a command at most this many periods after its state',
    validation: {bounds<>: [0, 100]}}
  command_pairing: {type: bool, default_value: true, nodes: [*plant],
    description: 'Take only commands that name a published state (false: any valid command answers the newest
      state, as a plain forward command controller)'}
  start_timeout: {type: double, default_value: 10.0, nodes: [*plant],
    description: 'Realtime: wait this long (s) for the command for state 0',
    validation: {gt<>: [0.0], bounds<>: [0.0, 3600.0]}}
  safe_action: {type: string, default_value: brake, nodes: [*plant], description: 'brake | zero_effort | damping',
    validation: {one_of<>: [[brake, zero_effort, damping]]}}
  damping: {type: double, default_value: 10.0, nodes: [*plant],
    description: 'Damping (N m s/rad) for the damping safe action', validation: {bounds<>: [0.0, 1.0e6]}}
  friction: {type: bool, default_value: true, nodes: [*plant], description: 'Include the model friction in the plant'}
  effort_limits: {type: double_array, default_value: [0.0], nodes: [*plant],
    description: "Actuator limits (N m) per joint; [0.0]: the model's limits",
    validation: {element_bounds<>: [0.0, 1.0e9]}}
  initial_positions: {type: double_array, nodes: [*plant], description: 'Initial joint positions (instead of the
      trajectory start)', validation: {element_bounds<>: [-1.0e6, 1.0e6]}}
wait_for_subscribers: {type: int, default_value: 1, nodes: [*plant, *ctl],
  description: 'Plant: start stepping once this many subscribers match joint_states; controller: send nothing until
    this many match the command topic', validation: {bounds<>: [0, 1000]}}
wait_for_setpoint_subscribers: {type: int, default_value: 0, nodes: [*traj],
  description: 'With announce_ready: and once this many setpoint readers matched our writer',
  validation: {bounds<>: [0, 1000]}}
wait_for_clock_subscribers: {type: int, default_value: 0, nodes: [*plant],
  description: 'Lockstep: and this many match /clock (a recorder too)', validation: {bounds<>: [0, 1000]}}
wait_for_ready: {type: string_list, default_value: '', nodes: [*plant],
  description: "And a message on each of these topics (other nodes' ~/ready)"}
wait_for_tracking_subscribers: {type: int, default_value: 0, nodes: [*ctl],
  description: 'And this many on ~/tracking_error (a recorder)', validation: {bounds<>: [0, 1000]}}
setpoint_timeout: {type: double, default_value: 0.05, nodes: [*ctl],
  description: 'A state newer than the newest setpoint by more than this (s) gets no command',
  validation: {gt<>: [0.0], bounds<>: [0.0, 3600.0]}}
max_setpoint_ahead: {type: double, default_value: 10.0, nodes: [*ctl],
  description: 'Drop setpoints stamped more than this (s) after the newest state',
  validation: {gt<>: [0.0], bounds<>: [0.0, 3600.0]}}
autostart: {type: bool, default_value: true, nodes: [*ctl],
  description: 'Lifecycle: configure and activate at start-up (false: configure only, inactive until activated)'}
activation_blend: {type: double, default_value: 0.5, nodes: [*ctl],
  description: 'On activation, start from the measured position and blend into the setpoints over this (s)',
  validation: {gt<>: [0.0], bounds<>: [0.0, 60.0]}}
max_setpoints: {type: int, default_value: 10000, nodes: [*ctl],
  description: 'Keep at most this many setpoints (a flood cannot grow memory)', validation: {bounds<>: [2, 10000000]}}
lookahead: {type: double, default_value: 0.2, nodes: [*traj],
  description: 'Publish setpoints this many seconds ahead of the newest state',
  validation: {gt<>: [0.0], bounds<>: [0.0, 60.0]}}
start_delay: {type: double, default_value: 0.0, nodes: [*traj],
  description: 'Hold the start point this long (s) after the first state, then move',
  validation: {bounds<>: [0.0, 3600.0]}}
publish_effort: {type: bool, default_value: false, nodes: [*traj],
  description: 'Fill effort with the model torque (forced on for the feed-forward law)'}
poll_period: {type: double, default_value: 0.01, nodes: [*traj],
  description: 'Once streaming, top up this often (s, wall time); 0: on every state',
  validation: {bounds<>: [0.0, 15.0]}}
resume_ramp: {type: double, default_value: 0.5, nodes: [*traj],
  description: 'After a feed hold, ramp trajectory time back to full rate over this (s)',
  validation: {gt<>: [0.0], bounds<>: [0.0, 3600.0]}}
resume_delay: {type: double, default_value: 0.05, nodes: [*traj],
  description: 'After a feed hold, start the ramp this long (s) after the newest state',
  validation: {bounds<>: [0.0, 60.0]}}
constraints:  # joint_trajectory_controller's constraints, for goals on ~/joint_trajectory
  goal_time: {type: double, default_value: 0.0, nodes: [*traj],
    description: 'A goal fails unless within goal_tolerance this long (s) after its end; 0: wait for ever',
    validation: {bounds<>: [0.0, 3600.0]}}
  stopped_velocity_tolerance: {type: double, default_value: 0.01, nodes: [*traj],
    description: 'A goal succeeds only with every |qd| at most this (rad/s or m/s); 0: not checked',
    validation: {bounds<>: [0.0, 1.0e6]}}
  goal_tolerance: {type: double_array, default_value: [0.0], nodes: [*traj],
    description: 'Per joint in model order: |q - final point| for success; 0: not checked; [0.0]: none',
    validation: {element_bounds<>: [0.0, 1.0e6]}}
  path_tolerance: {type: double_array, default_value: [0.0], nodes: [*traj],
    description: 'Per joint in model order: |q - q_d| along a goal, else it is aborted and the arm holds where
      it is; 0: not checked; [0.0]: none', validation: {element_bounds<>: [0.0, 1.0e6]}}
bag_path: {type: string, default_value: '', nodes: [*rec], description: 'Bag directory to create (must not exist)'}
topics: {type: string_array, nodes: [*rec],
  description: "Topics to record: stack topics, relative (resolved in this node's namespace) or absolute"}
controller_name: {type: string, default_value: computed_torque_controller, nodes: [*rec],
  description: 'Node name of the controller whose ~/tracking_error to record'}
flush_period: {type: double, default_value: 0.25, nodes: [*rec],
  description: 'Close the open chunk this often (s): what a SIGKILL can lose',
  validation: {gt<>: [0.0], bounds<>: [0.0, 3600.0]}}
batch_period: {type: double, default_value: 0.01, nodes: [*rec],
  description: 'Take queued messages this often (s); 0: as each arrives', validation: {bounds<>: [0.0, 10.0]}}
stats_file: {type: string, default_value: '', nodes: [*plant, *ctl, *traj, *rec],
  description: 'Write counts and timing here (JSON) on exit'}
announce_ready: {type: bool, default_value: false, nodes: [*ctl, *traj, *rec],
  description: 'Publish ~/ready once every subscription has a matched publisher'}
realtime_priority: {type: int, default_value: 0, nodes: [*plant, *ctl, *traj, *rec],
  description: 'SCHED_FIFO priority 1-99 for every thread (0: normal scheduling)', validation: {bounds<>: [0, 99]}}
realtime_cpus: {type: cpus, default_value: '', nodes: [*plant, *ctl, *traj, *rec],
  description: 'Pin the process to these CPUs (e.g. "1" or "0,1"; empty: any)'}
realtime_lock_memory: {type: bool, default_value: true, nodes: [*plant, *ctl, *traj, *rec],
  description: 'With realtime_priority: lock memory (mlockall)'}
"""

#: rclpy's own parameters (and prefixes): any node has them, rclpy checks them.
ROS_BUILTIN = ('use_sim_time', 'start_type_description_service', 'qos_overrides.')

#: The keys of a YAML chain robot section (model._parse_chain and the URDF form), besides one per joint.
ROBOT_KEYS = ('joints', 'gravity', 'tip', 'payload', 'friction_smoothing', 'urdf', 'tip_frame', 'robot_description')
JOINT_KEYS = ('type', 'origin', 'rpy', 'axis', 'mass', 'com', 'inertia', 'friction_viscous', 'friction_coulomb',
              'effort_limit')
PAYLOAD_KEYS = ('mass', 'position')
#: The trajectory keys a case given as a mapping may set (trajectory.cases.<case>.<key>, read as trajectory.<key>);
#: not task_axes, which the controller reads without knowing the case.
CASE_KEYS = ('duration', 'kind', 'ik', 'elbow', 'points', 'time_scaling', 'units', 'segment_durations', 'ik_seed')

_TYPES = {'double': 'a double', 'int': 'an integer', 'bool': 'true or false', 'string': 'a string',
          'double_array': 'a list of doubles', 'int_array': 'a list of integers', 'string_array': 'a list of strings',
          'string_list': 'a string or a list of strings', 'cpus': 'a CPU list ("0,1", an integer or a list)',
          'mapping': 'a mapping'}
_MISSING = object()


@dataclass(frozen=True)
class Spec:
    """One parameter: its type, default (_MISSING: none), description, validation, readers."""

    name: str
    type: str
    default: Any
    description: str
    nodes: tuple[str, ...]
    lo: float | None = None      # bounds, inclusive unless lo_open/hi_open
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    one_of: tuple[Any, ...] | None = None
    element: bool = False        # the bounds apply to each element of an array (or mapping value)

    @property
    def has_default(self) -> bool:
        return self.default is not _MISSING

    def range_text(self) -> str:
        if self.one_of is not None:
            return 'one of ' + ', '.join(str(v) for v in self.one_of)
        if self.lo is None and self.hi is None:
            return ''
        lo = '-inf' if self.lo is None else _num(self.lo)
        hi = 'inf' if self.hi is None else _num(self.hi)
        left = '(' if self.lo_open or self.lo is None else '['
        right = ')' if self.hi_open or self.hi is None else ']'
        return f'{left}{lo}, {hi}{right}'

    def expected(self) -> str:
        what, rng = _TYPES[self.type], self.range_text()
        if self.type == 'mapping':
            return f'{what} of doubles in {rng}' if rng else what
        if not rng:
            return what.replace('double', 'finite double') if 'double' in what else what
        if rng.startswith('one of'):
            return f'{what}, {rng}'
        return f'{what}{" each" if self.element else ""} in {rng}'


def _num(x: float) -> str:
    return str(int(x)) if x.is_integer() and abs(x) < 1e12 else f'{x:g}'


def _spec(name: str, d: Mapping[str, Any]) -> Spec:
    v = dict(d.get('validation') or {})
    lo, hi, lo_open, hi_open = None, None, False, False
    elem = any(k.startswith('element_') for k in v) or d['type'] == 'mapping'
    if 'bounds<>' in v or 'element_bounds<>' in v:
        lo, hi = (float(x) for x in v.get('bounds<>', v.get('element_bounds<>')))
    if 'gt<>' in v or 'element_gt<>' in v:
        lo, lo_open = float(v.get('gt<>', v.get('element_gt<>'))[0]), True
    if 'lt<>' in v:
        hi, hi_open = float(v['lt<>'][0]), True
    one_of = tuple(v['one_of<>'][0]) if 'one_of<>' in v else None
    return Spec(name, str(d['type']), d.get('default_value', _MISSING), ' '.join(str(d.get('description', '')).split()),
                tuple(d.get('nodes') or ()), lo, hi, lo_open, hi_open, one_of, elem)


def _parse(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Spec]:
    out: dict[str, Spec] = {}
    for key, d in tree.items():
        if key.startswith('_'):
            continue
        name = prefix + key
        out.update({name: _spec(name, d)} if 'type' in d else _parse(d, name + '.'))
    return out


#: dotted name -> Spec
SCHEMA: dict[str, Spec] = _parse(yaml.safe_load(_SCHEMA_YAML))


def spec(name: str) -> Spec | None:
    """The Spec of a dotted name, also for a key inside a mapping (robot.joint1.mass -> robot)."""
    if name in SCHEMA:
        return SCHEMA[name]
    case_key = name.split('.')[3:] if name.startswith('trajectory.cases.') else []
    if case_key:  # a case's own trajectory key: trajectory.cases.<case>.<key>
        return SCHEMA[f'trajectory.{case_key[0]}'] if case_key[0] in CASE_KEYS and len(case_key) == 1 else None
    for parent in ('robot', 'trajectory.cases'):
        if name.startswith(parent + '.'):
            return SCHEMA[parent]
    return None


def names_for(nodes: Iterable[str]) -> list[str]:
    wanted = set(nodes)
    return [n for n, s in SCHEMA.items() if wanted & set(s.nodes)]


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + '...'


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _in_range(s: Spec, x: float) -> bool:
    if not math.isfinite(x):
        return False
    if s.lo is not None and (x <= s.lo if s.lo_open else x < s.lo):
        return False
    if s.hi is not None and (x >= s.hi if s.hi_open else x > s.hi):
        return False
    return True


def check_value(name: str, value: Any, s: Spec | None = None) -> None:
    """ConfigError (one line: the name, the allowed type and range, the value) unless valid."""
    s = s if s is not None else spec(name)
    if s is None:
        return
    ok = True
    t = s.type
    if isinstance(value, tuple):
        value = list(value)
    if t == 'mapping':
        if name in SCHEMA:  # the section as a whole: its builder checks its shape
            ok = isinstance(value, Mapping)
        elif (s.lo is not None or s.hi is not None) and not (_is_number(value) and _in_range(s, float(value))):
            # a mapping's value (a case's duration)
            raise ConfigError(f'{name}: expected a double in {s.range_text()}, got {_short(value)}')
    elif t == 'double':
        ok = _is_number(value) and _in_range(s, float(value))
    elif t == 'int':
        ok = isinstance(value, int) and not isinstance(value, bool) and _in_range(s, float(value))
    elif t == 'bool':
        ok = isinstance(value, bool)
    elif t == 'string':
        ok = isinstance(value, str)
    elif t == 'double_array':
        ok = isinstance(value, list) and all(_is_number(v) and _in_range(s, float(v)) for v in value)
    elif t == 'int_array':
        ok = isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) and _in_range(s, float(v))
                                             for v in value)
    elif t == 'string_array':
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
    elif t == 'string_list':
        ok = isinstance(value, str) or (isinstance(value, list) and all(isinstance(v, str) for v in value))
    elif t == 'cpus':
        ok = isinstance(value, str) or (isinstance(value, int) and not isinstance(value, bool)) or (
            isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value))
    if ok and s.one_of is not None and t != 'mapping':
        ok = value in s.one_of
    if not ok:
        raise ConfigError(f'{name}: expected {s.expected()}, got {_short(value)}')


def _hint(name: str, known: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f'; did you mean {close[0]}?' if close else ''


def _builtin(name: str) -> bool:
    return any(name == b or (b.endswith('.') and name.startswith(b)) for b in ROS_BUILTIN)


def check_flat(flat: Mapping[str, Any], nodes: Iterable[str] = STACK_NODES, where: str = '',
               values_for: Iterable[str] | None = None) -> None:
    """Every dotted name in `flat` must be declared by one of `nodes`; the values of those
    read by `values_for` (default: `nodes`) must be valid. ConfigError (one line) otherwise."""
    nodes = tuple(nodes)
    known = names_for(nodes)
    readers = set(nodes if values_for is None else values_for)
    for name in sorted(flat):
        if _builtin(name):
            continue
        s = spec(name)
        if s is None or s.name not in known:
            whom = nodes[0] if len(nodes) == 1 else 'the stack'
            raise ConfigError(f'{where}{name}: unknown parameter (no node of {whom} declares it)'
                              + _hint(name, known))
        if readers & set(s.nodes):
            try:
                check_value(name, flat[name], s)
            except ConfigError as exc:
                raise ConfigError(f'{where}{exc}') from None


def check_robot_section(section: Any, where: str = '') -> None:
    """Unknown keys of a YAML chain robot section (a misspelt joint key would be left at its default)."""
    if not isinstance(section, Mapping):
        return  # the model builder says what is wrong
    joints = section.get('joints')
    joints = [j for j in joints if isinstance(j, str)] if isinstance(joints, list) else []
    for key, value in section.items():
        name = f'robot.{key}'
        if key in joints:
            keys = JOINT_KEYS
        elif key == 'payload':
            keys = PAYLOAD_KEYS
        elif key in ROBOT_KEYS:
            continue
        else:
            raise ConfigError(f'{where}{name}: unknown robot key (neither a robot key nor a joint of robot.joints '
                              f'{joints})' + _hint(key, list(ROBOT_KEYS) + joints).replace('mean ', 'mean robot.'))
        if isinstance(value, Mapping):
            for sub in value:
                if sub not in keys:
                    raise ConfigError(f'{where}{name}.{sub}: unknown key' + _hint(sub, keys).replace(
                        'mean ', f'mean {name}.'))


def check_params(params: Mapping[str, Any], nodes: Iterable[str] = STACK_NODES, where: str = '',
                 values_for: Iterable[str] | None = None) -> None:
    """check_flat and check_robot_section on a nested parameters mapping."""
    check_flat(flatten(params), nodes, where, values_for)
    if 'robot' in params:
        check_robot_section(params['robot'], where)


def section_nodes(key: str) -> tuple[str, ...]:
    """The stack nodes a params file section applies to: `/**`, `**`, `/**/name`, `/ns/name`, `name`."""
    last = key.rstrip('/').rsplit('/', 1)[-1]
    if last in ('**', '*'):
        return STACK_NODES
    return (last,) if last in STACK_NODES else ()


def check_params_file(source: str | Path | Mapping[str, Any], label: str = '') -> None:
    """Check a params file (path or parsed mapping) section by section against the schema:
    a wildcard section against every stack node's parameters, a node's section against that
    node's. Sections for nodes outside the stack are not ours to judge."""
    if isinstance(source, Mapping):
        data: Any = source
    else:
        load_params(source)  # its one-line errors for a missing file or bad YAML
        data = yaml.safe_load(Path(source).read_text())
        label = label or str(source)
    if not isinstance(data, Mapping):
        raise ConfigError(f'{label}: expected a mapping at the top level')
    sections = {k: v for k, v in data.items() if isinstance(v, Mapping) and 'ros__parameters' in v}
    if not sections:
        sections = {'/**': {'ros__parameters': data}}
    for key, block in sections.items():
        nodes = section_nodes(str(key))
        params = block.get('ros__parameters') or {}
        if not nodes:
            continue
        if not isinstance(params, Mapping):
            raise ConfigError(f'{label} [{key}]: ros__parameters: expected a mapping')
        check_params(params, nodes, f'{label} [{key}]: ' if label else f'[{key}]: ')

"""The stack's parameters: one declarative schema, robot_control/params/parameters.yaml, used to
declare the nodes' ROS parameters (ros/node_params.py: default, description, FloatingPointRange/
IntegerRange), to decide which are live at runtime (ros/live_params.py), to check params files
offline (the runner, before it starts a process) and to write docs/parameters.md (params/docs.py).

The file is written as generate_parameter_library's YAML is (ros2_controllers): per parameter a
`type`, `default_value` (absent: required or optional, the config builders decide), `read_only`,
`description` and `validation`, plus `nodes`: the stack nodes that read it, and `declared_by`: those
of them that declare it with its default (absent: all). Its header says what each key means.

A key is unknown when no node of the stack declares it for the node(s) the params file
gives it to; that is an error with a "did you mean" hint.
"""
from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from robot_control.core.validation import ConfigError
from robot_control.params.files import flatten, load_params, param, read_params_file

__all__ = ['Spec', 'SCHEMA', 'SCHEMA_FILE', 'STACK_NODES', 'ROS_BUILTIN', 'spec', 'value', 'names_for',
           'check_value', 'check_flat',
           'check_robot_section', 'check_params', 'section_nodes', 'check_params_file', 'ParamsFile',
           'read_checked']

STACK_NODES = ('sim_plant', 'computed_torque_controller', 'trajectory_publisher', 'bag_recorder')

#: The schema file (shipped with the package: setup.py package_data).
SCHEMA_FILE = Path(__file__).parent / 'parameters.yaml'

#: rclpy's own parameters (and prefixes): any node has them, rclpy checks them.
ROS_BUILTIN = ('use_sim_time', 'start_type_description_service', 'qos_overrides.')

#: The keys of a YAML chain robot section (model._parse_chain and the URDF form), besides one per joint.
ROBOT_KEYS = ('joints', 'gravity', 'tip', 'payload', 'friction_smoothing', 'urdf', 'tip_frame',
              'robot_description')
JOINT_KEYS = ('type', 'origin', 'rpy', 'axis', 'mass', 'com', 'inertia', 'friction_viscous',
              'friction_coulomb', 'effort_limit')
PAYLOAD_KEYS = ('mass', 'position')
#: The trajectory keys a case given as a mapping may set (trajectory.cases.<case>.<key>, read as
#: trajectory.<key>); not task_axes, which the controller reads without knowing the case.
CASE_KEYS = ('duration', 'kind', 'ik', 'elbow', 'points', 'time_scaling', 'units', 'segment_durations',
             'ik_seed', 'harmonics', 'excitation_seed', 'max_velocity')

_TYPES = {'double': 'a double', 'int': 'an integer', 'bool': 'true or false', 'string': 'a string',
          'double_array': 'a list of doubles', 'int_array': 'a list of integers',
          'string_array': 'a list of strings',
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
    read_only: bool = True       # false: live, a runtime set is in force from the next control step
    declared_by: tuple[str, ...] | None = None   # None: every node of `nodes` declares it (with a default)

    @property
    def has_default(self) -> bool:
        return self.default is not _MISSING

    def declared_in(self, node: str) -> bool:
        """Stack node `node` declares it at start-up: it reads it, it has a default,
        and `declared_by` allows."""
        return (self.has_default and node in self.nodes
                and (self.declared_by is None or node in self.declared_by))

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
        lo, hi = (float(x) for x in (v['bounds<>'] if 'bounds<>' in v else v['element_bounds<>']))
    if 'gt<>' in v or 'element_gt<>' in v:
        lo, lo_open = float((v['gt<>'] if 'gt<>' in v else v['element_gt<>'])[0]), True
    if 'lt<>' in v:
        hi, hi_open = float(v['lt<>'][0]), True
    one_of = tuple(v['one_of<>'][0]) if 'one_of<>' in v else None
    if not isinstance(d.get('read_only'), bool):
        raise ValueError(f'{SCHEMA_FILE.name}: {name}: read_only: expected true or false, got '
                         f'{d.get("read_only")!r}')
    declared_by = tuple(d['declared_by']) if 'declared_by' in d else None
    return Spec(name, str(d['type']), d.get('default_value', _MISSING),
                ' '.join(str(d.get('description', '')).split()),
                tuple(d.get('nodes') or ()), lo, hi, lo_open, hi_open, one_of, elem, d['read_only'],
                declared_by)


def _parse(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Spec]:
    out: dict[str, Spec] = {}
    for key, d in tree.items():
        if key.startswith('_'):
            continue
        name = prefix + key
        out.update({name: _spec(name, d)} if 'type' in d else _parse(d, name + '.'))
    return out


#: dotted name -> Spec
#: libyaml's safe loader where PyYAML has it: the same documents, parsed about 8x faster (every
#: node process loads this file at start-up)
_SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
SCHEMA: dict[str, Spec] = _parse(yaml.load(SCHEMA_FILE.read_text(), Loader=_SAFE_LOADER))


def spec(name: str) -> Spec | None:
    """The Spec of a dotted name, also for a key inside a mapping (robot.joint1.mass -> robot)."""
    if name in SCHEMA:
        return SCHEMA[name]
    case_key = name.split('.')[3:] if name.startswith('trajectory.cases.') else []
    if case_key:  # a case's own trajectory key: trajectory.cases.<case>.<key>
        return (SCHEMA[f'trajectory.{case_key[0]}']
                if case_key[0] in CASE_KEYS and len(case_key) == 1 else None)
    for parent in ('robot', 'trajectory.cases'):
        if name.startswith(parent + '.'):
            return SCHEMA[parent]
    return None


def default(name: str) -> Any:
    """The schema's default of parameter `name` (None when it has none)."""
    s = SCHEMA[name]
    return s.default if s.has_default else None


def value(params: Mapping[str, Any], name: str, kind: type | tuple[type, ...] | None = None) -> Any:
    """Dotted `name` from a nested mapping that node_params (or check_params) has checked: its value,
    or the schema's default when it is not there (a parameter a node reads but does not declare).
    With `kind`, a value of another type is a ConfigError naming it (for mappings not checked)."""
    if kind is not None:
        s = SCHEMA[name]
        return param(params, name, s.default if s.has_default else ..., kind)
    node: Any = params
    for part in name.split('.'):
        if not isinstance(node, Mapping) or part not in node:
            s = SCHEMA[name]
            if not s.has_default:
                raise ConfigError(f'{name}: missing parameter')
            return s.default
        node = node[part]
    return node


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
        elif ((s.lo is not None or s.hi is not None)
              and not (_is_number(value) and _in_range(s, float(value)))):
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
        ok = isinstance(value, list) and all(
            isinstance(v, int) and not isinstance(v, bool) and _in_range(s, float(v)) for v in value)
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
    keys: tuple[str, ...]
    for key, value in section.items():
        name = f'robot.{key}'
        if key in joints:
            keys = JOINT_KEYS
        elif key == 'payload':
            keys = PAYLOAD_KEYS
        elif key in ROBOT_KEYS:
            continue
        else:
            raise ConfigError(f'{where}{name}: unknown robot key (neither a robot key nor a joint of '
                              f'robot.joints {joints})'
                              + _hint(key, list(ROBOT_KEYS) + joints).replace('mean ', 'mean robot.'))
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


@dataclass(frozen=True)
class ParamsFile:
    """A params file read and checked once (read_checked): its YAML document and `params`, the
    merged `/**` parameters (what the offline builders take); for_node merges a node's section too."""

    path: Path
    document: Mapping[str, Any]
    params: Mapping[str, Any]

    def for_node(self, node_name: str) -> dict[str, Any]:
        return load_params(copy.deepcopy(self.document), node_name)


def read_checked(path: str | Path) -> ParamsFile:
    """Read a params file once and check it (check_params_file): ConfigError (one line) otherwise."""
    document = _document(path)
    check_params_file(document, str(path))
    return ParamsFile(Path(path), document, load_params(copy.deepcopy(document)))


def _document(path: str | Path) -> dict[str, Any]:
    data = read_params_file(path)
    if not isinstance(data, dict):
        raise ConfigError('params file: expected a mapping at the top level')   # as load_params says it
    return data


#: Parameters a params file may hold, all its sections together (ours have about 100).
MAX_PARAMETERS = 10_000


def check_params_file(source: str | Path | Mapping[str, Any], label: str = '') -> None:
    """Check a params file (path or parsed mapping) section by section against the schema:
    a wildcard section against every stack node's parameters, a node's section against that
    node's. Sections for nodes outside the stack are not ours to judge."""
    if isinstance(source, Mapping):
        data: Any = source
    else:
        data = _document(source)  # read once; its one-line errors for a missing file or bad YAML
        label = label or str(source)
    if not isinstance(data, Mapping):
        raise ConfigError(f'{label}: expected a mapping at the top level')
    sections = {k: v for k, v in data.items() if isinstance(v, Mapping) and 'ros__parameters' in v}
    if not sections:
        sections = {'/**': {'ros__parameters': data}}
    # every node's rcl parses every section, foreign ones too: 100k keys under another node
    # made each node's start-up take a minute
    count = sum(len(flatten(b['ros__parameters'])) for b in sections.values()
                if isinstance(b.get('ros__parameters'), Mapping))
    if count > MAX_PARAMETERS:
        raise ConfigError(f'{label}: {count} parameters, more than the {MAX_PARAMETERS} a params file '
                          'may hold (every node parses every section, other nodes\' too)')
    for key, block in sections.items():
        nodes = section_nodes(str(key))
        params = block.get('ros__parameters') or {}
        if not nodes:
            continue
        if not isinstance(params, Mapping):
            raise ConfigError(f'{label} [{key}]: ros__parameters: expected a mapping')
        check_params(params, nodes, f'{label} [{key}]: ' if label else f'[{key}]: ')

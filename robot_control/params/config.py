"""ROS 2 params files (`/**: ros__parameters: ...`) turned into core objects.

The same file configures every node (`--ros-args --params-file`) and the offline tools,
so a stack run and an offline run are built from identical parameters.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from robot_control.core.laws import LAWS, SERVO_LAWS, ControlLaw, Gains, make_law
from robot_control.core.model import RobotModel, resolve_urdf
from robot_control.core.plant import EncoderNoise
from robot_control.core.servo import SERVO_KEYS, ServoDrive
from robot_control.core.stability import SAMPLED_LIMIT, margins
from robot_control.core.trajectory import (
    TIME_SCALINGS,
    CartesianViaPoints,
    DampedLeastSquaresIK,
    JointViaPoints,
    PlanarTwoLinkIK,
    Trajectory,
)
from robot_control.core.validation import ConfigError, ModelError, capped
from robot_control.params.files import (
    flatten,
    float_list,
    int_list,
    load_params,
    merge_params,
    package_config_file,
    param,
    read_params_file,
    resolve_params_file,
    unflatten,
    with_changes,
)
from robot_control.params.schema import value

__all__ = ['load_params', 'merge_params', 'float_list', 'robot_section', 'load_model', 'flatten', 'unflatten',
           'param', 'build_model', 'build_trajectory',
           'case_params', 'build_gains', 'build_law', 'estimate_model', 'case_duration', 'with_changes',
           'plant_mode', 'build_servo', 'check_law_mode', 'read_params_file', 'resolve_params_file',
           'package_config_file', 'servo_from_params', 'check_sampled_stability', 'load_model_file',
           'encoder_noise']


def robot_section(source: str | Path | Mapping[str, Any]) -> dict[str, Any]:
    params = load_params(source)
    section = params.get('robot', params)
    if not isinstance(section, dict):
        raise ModelError('robot: expected a mapping')
    return section


def load_model(source: str | Path | Mapping[str, Any]) -> RobotModel:
    """A model from a params file (path) or its parsed mapping: the whole file, a
    `ros__parameters` block, or the `robot` namespace itself."""
    return RobotModel.from_robot_section(robot_section(source),
                                         source=str(source) if isinstance(source, (str, Path)) else '')


def build_model(params: Mapping[str, Any]) -> RobotModel:
    if 'robot' not in params and 'robot_description' not in params:
        raise ConfigError('robot: missing robot description (robot.* parameters or robot_description)')
    section = dict(params.get('robot') or {})
    if params.get('robot_description'):
        section['robot_description'] = params['robot_description']
    return RobotModel.from_robot_section(section)


def robot_description_text(params: Mapping[str, Any], model: RobotModel) -> str:
    """The URDF a viewer draws the arm from: the params' robot_description or robot.urdf file as
    given, else one written for the YAML chain (core.urdf.chain_urdf) of ``model``."""
    if params.get('robot_description'):
        return str(params['robot_description'])
    section = params.get('robot') or {}
    if 'urdf' in section:
        return Path(resolve_urdf(section['urdf'])).read_text()
    from robot_control.core.urdf import chain_urdf
    if model.description is None:
        raise ConfigError('robot: no YAML chain and no URDF to describe the arm')
    return chain_urdf(model.description)


def estimate_model(params: Mapping[str, Any], true_model: RobotModel, mass: float | None = None,
                   com: float | None = None, sign: float | None = None) -> RobotModel:
    """The controller's model: from controller.model_file (identified), else exact, or perturbed
    per controller.model_error (or overrides)."""
    model_file = str(value(params, 'controller.model_file', str))
    if model_file and mass is None and com is None:
        return load_model_file(model_file, true_model)
    m = float(value(params, 'controller.model_error.mass', (int, float))) if mass is None else mass
    c = float(value(params, 'controller.model_error.com', (int, float))) if com is None else com
    s = float(value(params, 'controller.model_error.sign', (int, float))) if sign is None else sign
    seed = param(params, 'controller.model_error.seed', None)
    if m == 0.0 and c == 0.0:
        return true_model
    try:
        return true_model.perturbed(mass=m, com=c, sign=s, seed=seed)
    except ModelError as exc:
        raise ConfigError(f'controller.model_error: {exc}') from None


def load_model_file(path: str | Path, structure: RobotModel) -> RobotModel:
    """The model of an identified-model file (`robot-control identify`) on `structure`'s
    kinematics; ConfigError (one line) for a file that is not one, of other joints, incomplete,
    or physically inconsistent."""
    from robot_control.core.identification import is_physically_consistent, parameter_names
    where = f'controller.model_file {path}'
    try:
        with open(path, 'rb') as f:
            doc = yaml.load(f.read(1 << 20), Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f'{where}: {capped(str(exc).splitlines()[0] if str(exc) else repr(exc))}') from None
    if not isinstance(doc, Mapping) or doc.get('kind') != 'robot_control identified model':
        raise ConfigError(f'{where}: not a model file of robot-control identify')
    if list(doc.get('joints') or []) != list(structure.joint_names):
        raise ConfigError(f'{where}: joints {doc.get("joints")} are not the robot\'s '
                          f'{list(structure.joint_names)}')
    got = doc.get('parameters')
    names = parameter_names(structure)
    if not isinstance(got, Mapping) or sorted(got) != sorted(names):
        raise ConfigError(f'{where}: parameters: expected the {len(names)} of identify ({names[0]}, ...)')
    try:
        theta = np.array([float(got[k]) for k in names])
    except (TypeError, ValueError):
        raise ConfigError(f'{where}: parameters: every value must be a number') from None
    if not np.all(np.isfinite(theta)) or not is_physically_consistent(theta, structure.dof):
        raise ConfigError(f'{where}: not physically consistent (a pseudo-inertia not positive definite, '
                          'a negative friction, or a value not finite)')
    return structure.with_dynamic_parameters(theta)


def case_duration(params: Mapping[str, Any], case: str | None) -> float:
    if case is None:
        d = param(params, 'trajectory.duration', kind=(int, float))
    else:
        cases = param(params, 'trajectory.cases', {})
        if case not in cases:
            raise ConfigError(f'trajectory.cases: unknown case {case!r}; expected one of {sorted(cases)}')
        d = cases[case]
        if isinstance(d, Mapping):  # a case with its own trajectory keys
            d = param(params, f'trajectory.cases.{case}.duration')
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not np.isfinite(d) or d <= 0:
        raise ConfigError(f'trajectory.duration: must be a positive number, got {d!r}')
    return float(d)


def _task_axes(params: Mapping[str, Any]) -> list[int]:
    axes = int_list(params, 'trajectory.task_axes', [0, 1, 2])
    if not axes or any(a not in (0, 1, 2) for a in axes) or len(set(axes)) != len(axes):
        raise ConfigError(f'trajectory.task_axes: expected distinct indices in 0..2, got {axes}')
    return axes


def case_params(params: Mapping[str, Any], case: str | None) -> Mapping[str, Any]:
    """`params` with a case's own trajectory keys (a case given as a mapping: kind, points, ...)
    over `trajectory`; unchanged for a case that is only a duration."""
    own = param(params, 'trajectory.cases', {}).get(case) if case else None
    if not isinstance(own, Mapping):
        return params
    out = dict(params)
    out['trajectory'] = {**params['trajectory'], **{k: v for k, v in own.items() if k != 'duration'}}
    return out


def build_trajectory(params: Mapping[str, Any], model: RobotModel, case: str | None = None) -> Trajectory:
    total = case_duration(params, case)
    params = case_params(params, case)
    kind = param(params, 'trajectory.kind', kind=str)
    scaling_name = value(params, 'trajectory.time_scaling', str)
    if scaling_name not in TIME_SCALINGS:
        raise ConfigError(f'trajectory.time_scaling: expected one of {sorted(TIME_SCALINGS)}, got '
                          f'{scaling_name!r}')
    scaling = TIME_SCALINGS[scaling_name]
    if kind == 'excitation':
        from robot_control.core.excitation import excitation_for
        start = float_list(params, 'trajectory.points')
        if value(params, 'trajectory.units', str) == 'deg':   # as a joint case's points
            start = np.radians(start)
        if start.shape[0] < model.dof:
            raise ConfigError(f'trajectory.points: an excitation starts at its first point ({model.dof} '
                              'joint values)')
        harmonics = int(value(params, 'trajectory.harmonics', int))
        draws = int(value(params, 'trajectory.excitation_seed', int))
        vmax = float(value(params, 'trajectory.max_velocity', (int, float)))
        try:
            return excitation_for(model, start[:model.dof], total, harmonics, draws, candidates=10,
                                  max_velocity=vmax)
        except ValueError as exc:
            raise ConfigError(f'trajectory: {exc}') from None
    if kind == 'joint':
        dim = model.dof
        units = value(params, 'trajectory.units', str)
        if units not in ('rad', 'deg'):
            raise ConfigError(f'trajectory.units: expected rad or deg, got {units!r}')
        scale = np.pi / 180.0 if units == 'deg' else 1.0
    elif kind == 'cartesian':
        axes = _task_axes(params)
        if not axes or any(a not in (0, 1, 2) for a in axes) or len(set(axes)) != len(axes):
            raise ConfigError(f'trajectory.task_axes: expected distinct indices in 0..2, got {axes}')
        dim, scale = len(axes), 1.0
    else:
        raise ConfigError(f'trajectory.kind: expected joint or cartesian, got {kind!r}')
    flat = float_list(params, 'trajectory.points')
    if flat.shape[0] % dim or flat.shape[0] < 2 * dim:
        raise ConfigError(f'trajectory.points: expected a multiple of {dim} values (at least two points)')
    points = flat.reshape(-1, dim) * scale
    nseg = len(points) - 1
    if 'segment_durations' in params.get('trajectory', {}):
        durs = float_list(params, 'trajectory.segment_durations', nseg)
        durs = durs * (total / durs.sum())
    else:
        durs = np.full(nseg, total / nseg)
    if kind == 'joint':
        return JointViaPoints(points, durs, scaling)
    ik_name = value(params, 'trajectory.ik', str)
    if ik_name == 'planar_2r':
        ik: PlanarTwoLinkIK | DampedLeastSquaresIK = PlanarTwoLinkIK.for_model(
            model, value(params, 'trajectory.elbow', (int, float)))  # checked there: +1 or -1
    elif ik_name == 'dls':
        seed = float_list(params, 'trajectory.ik_seed', model.dof)
        ik = DampedLeastSquaresIK(model, axes, seed)
    else:
        raise ConfigError(f'trajectory.ik: expected planar_2r or dls, got {ik_name!r}')
    try:
        return CartesianViaPoints(model, points, durs, ik, axes, scaling)
    except ValueError as exc:
        raise ConfigError(f'trajectory: {exc}') from None


def build_gains(params: Mapping[str, Any], dof: int, prefix: str = 'controller') -> Gains:
    section = param(params, prefix, {})
    if 'kp' in section or 'kv' in section:
        return Gains(float_list(params, f'{prefix}.kp', dof), float_list(params, f'{prefix}.kv', dof))
    return Gains.from_natural_frequency(float_list(params, f'{prefix}.natural_frequency', dof),
                                        float_list(params, f'{prefix}.damping_ratio', dof))


#: Laws with alpha = I: their gains act on the real joint inertia (controller.joint_inertia scales them).
UNIT_ALPHA_LAWS = ('pd', 'pd_gravity', 'reference_shaping', 'reference_shaping_model')


def build_law(params: Mapping[str, Any], model_estimate: RobotModel, law: str | None = None) -> ControlLaw:
    name = law if law is not None else param(params, 'controller.law', kind=str)
    if name not in LAWS:
        raise ConfigError(f'controller.law: unknown law {name!r}; expected one of {", ".join(LAWS)}')
    if name in SERVO_LAWS:  # the hardware's gains: controller.* gains do not apply
        drive = servo_from_params(params, model_estimate.dof)
        return make_law(name, model_estimate, Gains(drive.kp, drive.kv), servo=drive)
    gains = build_gains(params, model_estimate.dof)
    if name in UNIT_ALPHA_LAWS and 'joint_inertia' in param(params, 'controller', {}):
        # w and zeta are the loop's at this inertia: alpha = I laws need Kp J, Kv J (as computed torque's
        # M_hat)
        inertia = float_list(params, 'controller.joint_inertia', model_estimate.dof)
        if np.any(inertia <= 0):
            raise ConfigError(f'controller.joint_inertia: must be > 0, got {inertia.tolist()}')
        gains = Gains(gains.kp * inertia, gains.kv * inertia)
    axes = _task_axes(params)
    task_gains = None
    ctl = param(params, 'controller', {})
    if 'task_natural_frequency' in ctl:
        task_gains = Gains.from_natural_frequency(
            float_list(params, 'controller.task_natural_frequency', len(axes)),
            float_list(params, 'controller.task_damping_ratio', len(axes)))
    if name == 'adaptive_computed_torque':
        from robot_control.core.adaptive import AdaptiveComputedTorque
        lam = [float(x) for x in value(params, 'controller.adaptation.lambda', list)]
        gamma = float(value(params, 'controller.adaptation.gamma', (int, float)))
        try:
            adaptive = AdaptiveComputedTorque(model_estimate, gains, gamma,
                                              lam=None if lam == [0.0] else np.array(lam))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        adaptive.frozen = bool(value(params, 'controller.adaptation.freeze', bool))
        return adaptive
    return make_law(name, model_estimate, gains, task_gains=task_gains, task_axes=axes)


def encoder_noise(params: Mapping[str, Any]) -> EncoderNoise | None:
    """plant.encoder_noise as the core's EncoderNoise; None when it adds none."""
    def number(key: str) -> float:
        return float(value(params, f'plant.encoder_noise.{key}', (int, float)))
    noise = EncoderNoise(number('position_stddev'), number('velocity_stddev'), number('resolution'),
                         int(value(params, 'plant.encoder_noise.seed', int)))
    return noise if noise.active else None


def plant_mode(params: Mapping[str, Any]) -> str:
    """plant.mode: effort (commands are joint efforts) or servo (position references to the servo)."""
    from robot_control.core.plant import PLANT_MODES
    mode: str = value(params, 'plant.mode', str)
    if mode not in PLANT_MODES:
        raise ConfigError(f'plant.mode: expected one of {", ".join(PLANT_MODES)}, got {mode!r}')
    return mode


def build_servo(params: Mapping[str, Any], dof: int) -> Any:
    """The plant's servo hardware (a ServoDrive) in servo mode, else None."""
    if plant_mode(params) != 'servo':
        return None
    return servo_from_params(params, dof)


def check_law_mode(law: str, mode: str) -> None:
    """The servo_* laws command the servo plant's positions; the others, an effort plant."""
    if (law in SERVO_LAWS) != (mode == 'servo'):
        raise ConfigError(f'controller.law: {law} ' + (
            'commands positions: it needs plant.mode servo' if law in SERVO_LAWS else
            f'commands efforts; plant.mode {mode} takes position references (use one of '
            f'{", ".join(SERVO_LAWS)})'))


def servo_from_params(params: Mapping[str, Any], dof: int) -> ServoDrive:
    """From the params file's `servo` section; a missing or bad key is a ConfigError naming it."""
    section = params.get('servo')
    if not isinstance(section, Mapping):
        raise ConfigError('servo: missing section (plant.mode servo and the servo_* laws need the servo '
                          'hardware: kp, kv, motor_constant, resistance, gear_ratio, rotor_inertia, '
                          'backlash, voltage_limit per joint)')
    unknown = sorted(set(section) - set(SERVO_KEYS))
    if unknown:
        raise ConfigError(f'servo.{unknown[0]}: unknown key; expected some of {", ".join(SERVO_KEYS)}')
    values = {k: float_list(params, f'servo.{k}', dof, default=[0.0] * dof if k == 'backlash' else ...)
              for k in SERVO_KEYS}
    return ServoDrive(**values)


#: Laws with alpha = M_hat: their servo loop sees the model's mass ratio r = M_hat / M.
MODEL_ALPHA_LAWS = ('computed_torque', 'feedforward', 'cartesian_computed_torque', 'adaptive_computed_torque')


def check_sampled_stability(params: Mapping[str, Any], law: ControlLaw, rate_hz: float) -> str:
    """Refuse (ConfigError, one line naming the setting, the value and the limit) gains, damping
    and model error that put the sampled loop past its stability limit at `rate_hz`
    (core/stability.py), unless controller.allow_unstable_gains; then return the warning to log.
    '' when stable, and for the laws whose loop does not see M_hat (alpha = I, servo)."""
    if law.name not in MODEL_ALPHA_LAWS:
        return ''
    dt = 1.0 / float(rate_hz)
    mass = float(value(params, 'controller.model_error.mass', (int, float)))
    ratio = 1.0 + abs(mass)
    ctl = param(params, 'controller', {})
    loops: list[tuple[str, Gains, list[str]]] = []
    task_gains = getattr(law, 'task_gains', None)
    if isinstance(task_gains, Gains):
        axes = [f'tip {"xyz"[a]}' for a in getattr(law, 'axes', range(len(task_gains.kp)))]
        loops.append(('controller.task_natural_frequency/task_damping_ratio', task_gains, axes))
    joint_source = ('controller.kp/kv' if ('kp' in ctl or 'kv' in ctl)
                    else 'controller.natural_frequency/damping_ratio')
    loops.append((joint_source, law.gains, list(law.model.joint_names)))
    for source, gains, names in loops:
        for m in margins(gains.kp, gains.kv, dt, ratio):
            if m.stable:
                continue
            if m.kv_dt >= SAMPLED_LIMIT:
                why = (f'Kv dt = {m.kv_dt / ratio:.3g} x mass ratio {ratio:.3g} = {m.kv_dt:.3g}, '
                       f'past the sampled limit {SAMPLED_LIMIT:g}')
            else:   # light damping: Kp dt >= 2 Kv
                kp, kv = float(gains.kp[m.index]), float(gains.kv[m.index])
                why = f'Kp dt = {kp * dt:.3g} is not below 2 Kv = {2 * kv:.3g}'
            line = (f'{source}: unstable at {rate_hz:g} Hz: {names[m.index]} has {why}'
                    f' (spectral radius {m.radius:.3g} >= 1; controller.model_error.mass {mass:g})')
            if bool(value(params, 'controller.allow_unstable_gains', bool)):
                return line + '; accepted: controller.allow_unstable_gains is true'
            raise ConfigError(line + '; lower the gains or set controller.allow_unstable_gains: true')
    return ''

"""Rigid-body model of a serial manipulator, in the lecture's terms.

tau = M(q) qdd + C(q, qd) + G(q) + F(qd), with C the Coriolis/centripetal vector C(q, qd) qd.
Pinocchio does the rigid-body algorithms (CRBA, RNEA, ABA, Jacobians); this module only
builds its model from our YAML description or a URDF, and adds joint friction, which
Pinocchio's RNEA does not model.
"""
from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import pinocchio as pin

from robot_control.core.validation import ModelError, as_vector

__all__ = ['JointSpec', 'Payload', 'ChainDescription', 'RobotModel', 'ModelError', 'chain_friction',
           'resolve_urdf']

JOINT_TYPES = ('revolute', 'prismatic')


@dataclass(frozen=True)
class JointSpec:
    """One joint and the link it moves; frames follow URDF conventions."""

    name: str
    type: str
    origin: np.ndarray            # joint frame position in the parent frame at q = 0
    rpy: np.ndarray               # joint frame orientation in the parent frame
    axis: np.ndarray              # unit axis in the joint frame
    mass: float
    com: np.ndarray               # link CG in the joint frame
    inertia: np.ndarray           # 3x3 inertia about the CG, joint-frame axes
    friction_viscous: float = 0.0
    friction_coulomb: float = 0.0
    effort_limit: float = np.inf


@dataclass(frozen=True)
class Payload:
    """A point mass rigidly attached to the last link."""

    mass: float
    position: np.ndarray          # in the last joint's frame


@dataclass(frozen=True)
class ChainDescription:
    """A serial chain as described in config/*.yaml (the `robot` parameter namespace)."""

    joints: tuple[JointSpec, ...]
    gravity: np.ndarray
    tip: np.ndarray | None        # tip point in the last joint's frame
    payload: Payload | None = None
    friction_smoothing: float = 1e-3  # m/s or rad/s: Coulomb term is tanh(qd / this)

    def perturbed(self, mass: float | Sequence[float], com: float | Sequence[float],
                  sign: float | Sequence[float]) -> ChainDescription:
        """Scale every mass by (1 + sign mass) and every CG offset by (1 + sign com).

        `mass`, `com` and `sign` are each one value for all links or one per link (the
        robustness study draws a mass and a CG error per link). Inertias about the CG scale
        with the mass. The payload's mass is scaled with the last link's mass factor; its
        position is the tip, which is kinematics and stays exact (as in the lecture).
        """
        n = len(self.joints)

        def per_link(v: float | Sequence[float]) -> list[float]:
            if np.isscalar(v):  # np.isscalar does not narrow the type for mypy
                return [float(cast(float, v))] * n
            return [float(x) for x in cast(Sequence[float], v)]
        km = [1.0 + s * m for s, m in zip(per_link(sign), per_link(mass), strict=True)]
        kc = [1.0 + s * c for s, c in zip(per_link(sign), per_link(com), strict=True)]
        joints = tuple(replace(j, mass=j.mass * a, com=j.com * b, inertia=j.inertia * a)
                       for j, a, b in zip(self.joints, km, kc, strict=True))
        payload = None if self.payload is None else replace(self.payload, mass=self.payload.mass * km[-1])
        return replace(self, joints=joints, payload=payload)

    @staticmethod
    def from_mapping(data: Mapping[str, Any]) -> ChainDescription:
        return _parse_chain(data)


@dataclass
class _Friction:
    viscous: np.ndarray
    coulomb: np.ndarray
    smoothing: float

    def torque(self, qd: np.ndarray) -> np.ndarray:
        """F(qd): viscous plus Coulomb, the latter smoothed by tanh near zero speed (any batch shape)."""
        return cast(np.ndarray, self.viscous * qd + self.coulomb * np.tanh(qd / self.smoothing))


class RobotModel:
    """M, C, G, F, kinematics and dynamics of one serial manipulator (Pinocchio inside).

    Every method takes and returns numpy arrays and rejects wrong lengths or non-finite
    values with a ValueError that names the argument.
    """

    def __init__(self, model: pin.Model, tip_frame: str | None, friction: _Friction,
                 description: ChainDescription | None = None, source: str = '') -> None:
        if model.nq != model.nv:
            raise ModelError('robot: joints with nq != nv (continuous or free joints) are not supported')
        self._model = model
        self._data = model.createData()
        self._friction = friction
        self.description = description
        self.source = source
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.dof: int = model.nv
        self.effort_limits: np.ndarray = np.array(model.effortLimit, dtype=float).copy()
        # a URDF's <limit lower upper velocity>; +-inf for a YAML chain (it states none)
        self.position_lower: np.ndarray = np.array(model.lowerPositionLimit, dtype=float).copy()
        self.position_upper: np.ndarray = np.array(model.upperPositionLimit, dtype=float).copy()
        self.velocity_limits: np.ndarray = np.array(model.velocityLimit, dtype=float).copy()
        self.tip_frame = tip_frame
        self._tip_id: int | None = None
        if tip_frame is not None:
            if not model.existFrame(tip_frame):
                raise ModelError(f'robot.tip_frame: frame {tip_frame!r} does not exist in the model')
            self._tip_id = model.getFrameId(tip_frame)
        self._zero = np.zeros(self.dof)
        self._lower = np.tril_indices(self.dof, -1)
        self._polar: tuple[Any, ...] | None = None   # passive_regressor's two models, made when first used
        self._has_friction = bool(np.any(friction.viscous) or np.any(friction.coulomb))

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_robot_section(cls, section: Mapping[str, Any], source: str = '') -> RobotModel:
        """Build from the `robot` namespace of a description: a YAML chain, or a URDF
        (`urdf` or `robot_description`). Reading params files is config's business
        (`config.load_model`), so this module does not know their layout."""
        if 'urdf' in section or 'robot_description' in section:
            return cls.from_urdf(section.get('robot_description') or resolve_urdf(section['urdf']),
                                 tip_frame=section.get('tip_frame'),
                                 joints=section.get('joints'),
                                 gravity=section.get('gravity'))
        return cls.from_description(_parse_chain(section), source=source)

    @classmethod
    def from_description(cls, desc: ChainDescription, source: str = '') -> RobotModel:
        model = pin.Model()
        model.name = 'chain'
        model.gravity = pin.Motion(np.asarray(desc.gravity, dtype=float), np.zeros(3))
        parent = 0
        for spec in desc.joints:
            placement = pin.SE3(pin.rpy.rpyToMatrix(*spec.rpy), np.asarray(spec.origin, dtype=float))
            jmodel = (pin.JointModelRevoluteUnaligned(spec.axis) if spec.type == 'revolute'
                      else pin.JointModelPrismaticUnaligned(spec.axis))
            inf = np.array([np.inf])
            jid = model.addJoint(parent, jmodel, placement, spec.name,
                                 np.array([spec.effort_limit]), inf, -inf, inf)
            model.appendBodyToJoint(jid, pin.Inertia(spec.mass, spec.com, spec.inertia), pin.SE3.Identity())
            model.addJointFrame(jid)
            model.addBodyFrame(spec.name + '_link', jid, pin.SE3.Identity(), len(model.frames) - 1)
            parent = jid
        if desc.payload is not None and desc.payload.mass > 0:
            model.appendBodyToJoint(parent,
                                    pin.Inertia(desc.payload.mass, desc.payload.position, np.zeros((3, 3))),
                                    pin.SE3.Identity())
        tip = None
        if desc.tip is not None:
            tip = 'tip'
            model.addFrame(pin.Frame(tip, parent, len(model.frames) - 1,
                                     pin.SE3(np.eye(3), np.asarray(desc.tip, dtype=float)),
                                     pin.FrameType.OP_FRAME))
        return cls(model, tip, chain_friction(desc), desc, source)

    @classmethod
    def from_urdf(cls, urdf: str | Path, tip_frame: str | None = None, joints: list[str] | None = None,
                  gravity: Any = None) -> RobotModel:
        """Build from a URDF file path or XML string; joints not in `joints` are locked at 0."""
        text = str(urdf)
        try:
            if text.lstrip().startswith('<'):
                model = pin.buildModelFromXML(text)
            else:
                if not Path(text).is_file():
                    raise ModelError(f'robot.urdf: file {text!r} does not exist')
                model = pin.buildModelFromUrdf(text)
        except ModelError:
            raise
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError with long text
            raise ModelError(f'robot.urdf: the URDF does not parse: {str(exc).splitlines()[0]}') from exc
        if joints:
            unknown = [j for j in joints if not model.existJointName(j)]
            if unknown:
                raise ModelError(f'robot.joints: {unknown} not in the URDF (has {list(model.names[1:])})')
            lock = [model.getJointId(n) for n in model.names[1:] if n not in joints]
            if lock:
                model = pin.buildReducedModel(model, lock, pin.neutral(model))
        if gravity is not None:
            model.gravity = pin.Motion(as_vector('robot.gravity', gravity, 3), np.zeros(3))
        zeros = np.zeros(model.nv)
        return cls(model, tip_frame, _Friction(zeros.copy(), zeros.copy(), 1e-3), None,
                   text if not text.lstrip().startswith('<') else '<urdf string>')

    def perturbed(self, mass: float = 0.10, com: float = 0.05, sign: float = +1.0,
                  seed: int | None = None) -> RobotModel:
        """The controller's estimate: masses off by `mass`, CG offsets by `com` (fractions).

        With `seed`, each body gets its own sign drawn from a fixed-seed generator;
        otherwise every error has the sign `sign`.
        """
        if not (np.isfinite(mass) and np.isfinite(com) and abs(mass) < 1 and abs(com) < 1):
            raise ModelError('perturbed: mass and com errors must be fractions in (-1, 1), '
                             f'got {mass}, {com}')
        if sign not in (-1, 1, -1.0, 1.0):
            raise ModelError(f'perturbed: sign must be +1 or -1, got {sign!r}')
        rng = np.random.default_rng(seed) if seed is not None else None
        signs = [float(rng.choice([-1.0, 1.0])) if rng is not None else float(sign) for _ in range(self.dof)]
        if self.description is not None:
            return RobotModel.from_description(self.description.perturbed(mass, com, signs), self.source)
        model = copy.deepcopy(self._model)
        for i in range(1, model.njoints):
            s = signs[i - 1]
            old = model.inertias[i]
            km, kc = 1.0 + s * mass, 1.0 + s * com
            model.inertias[i] = pin.Inertia(old.mass * km, old.lever * kc, old.inertia * km)
        est = RobotModel(model, self.tip_frame, copy.deepcopy(self._friction), None, self.source)
        return est

    def with_armature(self, armature: Any) -> RobotModel:
        """This model with `armature` (kg m^2 per joint) added to the diagonal of M: a motor's
        rotor inertia reflected through its gear (Pinocchio's ABA and CRBA include it)."""
        model = copy.deepcopy(self._model)
        model.armature = as_vector('armature', armature, self.dof).copy()
        return RobotModel(model, self.tip_frame, copy.deepcopy(self._friction), self.description, self.source)

    # -- dynamics -----------------------------------------------------------------------
    def _q(self, name: str, x: Any) -> np.ndarray:
        return as_vector(name, x, self.dof)

    def mass_matrix(self, q: Any) -> np.ndarray:
        """M(q), symmetric positive definite, n x n."""
        return self.mass_matrix_unchecked(self._q('q', q))

    def gravity(self, q: Any) -> np.ndarray:
        """G(q)."""
        return cast(np.ndarray,
                    pin.computeGeneralizedGravity(self._model, self._data, self._q('q', q)).copy())

    def coriolis(self, q: Any, qd: Any) -> np.ndarray:
        """C(q, qd): the Coriolis/centripetal torque vector (C matrix times qd)."""
        q, qd = self._q('q', q), self._q('qd', qd)
        return cast(np.ndarray, pin.rnea(self._model, self._data, q, qd, self._zero) - self.gravity(q))

    def friction(self, qd: Any) -> np.ndarray:
        """F(qd): viscous plus Coulomb friction, the latter smoothed by tanh near zero speed."""
        return self._friction.torque(self._q('qd', qd))

    @property
    def has_friction(self) -> bool:
        return self._has_friction

    # -- dynamic parameters (identification) --------------------------------------------
    @property
    def friction_smoothing(self) -> float:
        return float(self._friction.smoothing)

    def dynamic_parameters(self) -> np.ndarray:
        """theta: per moving body Pinocchio's 10 inertial parameters in its joint frame (m, m c,
        I_xx, I_xy, I_yy, I_xz, I_yz, I_zz about the frame origin), then every joint's viscous
        and then every joint's Coulomb friction: 12 n values, linear in tau."""
        bodies = [self._model.inertias[i].toDynamicParameters() for i in range(1, self._model.njoints)]
        return np.concatenate([*bodies, self._friction.viscous, self._friction.coulomb])

    def regressor(self, q: Any, qd: Any, qdd: Any) -> np.ndarray:
        """Y(q, qd, qdd), n x 12 n, with tau = M qdd + C + G + F = Y theta (dynamic_parameters)."""
        q, qd, qdd = self._q('q', q), self._q('qd', qd), self._q('qdd', qdd)
        rigid = pin.computeJointTorqueRegressor(self._model, self._data, q, qd, qdd)
        return np.hstack([rigid, np.diag(qd), np.diag(np.tanh(qd / self._friction.smoothing))])

    def rigid_regressor(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """The rigid-body part of `regressor` (n x 10 n), unchecked, for laws that checked once."""
        return cast(np.ndarray, pin.computeJointTorqueRegressor(self._model, self._data, q, qd, qdd))

    def passive_regressor(self, q: np.ndarray, qd: np.ndarray, qr_d: np.ndarray,
                          qr_dd: np.ndarray) -> np.ndarray:
        """Slotine and Li's rigid-body regressor, n x 10 n, unchecked: its product with the
        inertial parameters is M qr'' + C(q, qd) qr' + G, with C from Christoffel symbols.

        C(q, qd) qr' is the symmetric bilinear form b(qd, qr') whose diagonal b(v, v) = c(v) is
        Pinocchio's velocity term, so b(a, b) = c((a + b) / 2) - c((a - b) / 2) (polarisation, c
        quadratic). Two joint-torque regressors give it with the inertia and gravity terms: the
        first at velocity (qd + qr') / 2 and acceleration qr'', the second at (qd - qr') / 2 with
        no acceleration, on a copy of the model without gravity."""
        if self._polar is None:
            m0 = copy.deepcopy(self._model)
            m0.gravity = pin.Motion.Zero()
            self._polar = (m0, m0.createData())
        m0, d0 = self._polar
        u = 0.5 * (qd + qr_d)
        a = pin.computeJointTorqueRegressor(self._model, self._data, q, u, qr_dd)
        b = pin.computeJointTorqueRegressor(m0, d0, q, u - qr_d, self._zero)
        return cast(np.ndarray, a - b)

    def mass_matrix_unchecked(self, q: np.ndarray) -> np.ndarray:
        """`mass_matrix`, for laws that checked their inputs once."""
        m = pin.crba(self._model, self._data, q).copy()   # its upper triangle: mirror it
        m[self._lower] = m.T[self._lower]
        return cast(np.ndarray, m)

    def with_dynamic_parameters(self, theta: Any) -> RobotModel:
        """This model with the inertias and friction of theta (dynamic_parameters' layout); it is
        not checked for physical consistency here (core/identification.py is)."""
        n = self.dof
        theta = as_vector('theta', theta, 12 * n)
        model = copy.deepcopy(self._model)
        for i in range(1, model.njoints):
            model.inertias[i] = pin.Inertia.FromDynamicParameters(theta[10 * (i - 1):10 * i].copy())
        friction = _Friction(theta[10 * n:11 * n].copy(), theta[11 * n:].copy(), self._friction.smoothing)
        return RobotModel(model, self.tip_frame, friction, None, self.source)

    @property
    def total_mass(self) -> float:
        """The mass the joints carry (kg): every link but the base fixed to the world, links
        fixed to a moving one (a hand, a flange) included."""
        return float(pin.computeTotalMass(self._model))

    def inverse_dynamics(self, q: Any, qd: Any, qdd: Any, friction: bool = True) -> np.ndarray:
        """tau = M(q) qdd + C(q, qd) + G(q) + F(qd), by one RNEA pass (without F if not `friction`)."""
        q, qd, qdd = self._q('q', q), self._q('qd', qd), self._q('qdd', qdd)
        tau = pin.rnea(self._model, self._data, q, qd, qdd)
        return cast(np.ndarray, tau + self.friction(qd) if friction and self.has_friction else tau.copy())

    def inverse_dynamics_rows(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """inverse_dynamics (friction included) of each row of the (k, n) arrays, checked once."""
        q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
        if not (q.shape == qd.shape == qdd.shape and q.ndim == 2 and q.shape[1] == self.dof):
            raise ValueError(f'q, qd, qdd: expected three (k, {self.dof}) arrays, got {q.shape}, {qd.shape}, '
                             f'{qdd.shape}')
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))):
            raise ValueError('q, qd, qdd: must be finite')
        m, d = self._model, self._data
        tau = np.array([pin.rnea(m, d, q[k], qd[k], qdd[k]) for k in range(len(q))]).reshape(q.shape)
        return cast(np.ndarray, tau + self._friction.torque(qd) if self.has_friction else tau)

    def forward_dynamics(self, q: Any, qd: Any, tau: Any) -> np.ndarray:
        """qdd = M(q)^-1 (tau - C - G - F), by ABA."""
        return self.forward_dynamics_unchecked(self._q('q', q), self._q('qd', qd), self._q('tau', tau))

    def forward_dynamics_unchecked(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """forward_dynamics without input checks, for integrators that checked once per step."""
        if self._has_friction:
            tau = tau - self._friction.torque(qd)
        return cast(np.ndarray, pin.aba(self._model, self._data, q, qd, tau).copy())

    # -- kinematics ---------------------------------------------------------------------
    def _tip(self) -> int:
        if self._tip_id is None:
            raise ModelError('robot.tip: this model has no tip frame')
        return self._tip_id

    @property
    def has_tip(self) -> bool:
        return self._tip_id is not None

    def forward_kinematics(self, q: Any) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (3,) and orientation (3x3) in the world frame."""
        fid = self._tip()
        q = self._q('q', q)
        pin.forwardKinematics(self._model, self._data, q)
        placement = pin.updateFramePlacement(self._model, self._data, fid)
        return placement.translation.copy(), placement.rotation.copy()

    def tip_position(self, q: Any) -> np.ndarray:
        return self.forward_kinematics(q)[0]

    def jacobian(self, q: Any) -> np.ndarray:
        """6 x n tip Jacobian (linear rows first) in world-aligned axes at the tip."""
        fid = self._tip()
        q = self._q('q', q)
        return cast(np.ndarray,
                    pin.computeFrameJacobian(self._model, self._data, q, fid, pin.LOCAL_WORLD_ALIGNED).copy())

    def jacobian_dot_qd(self, q: Any, qd: Any) -> np.ndarray:
        """Jdot qd (6,): the tip's classical acceleration when qdd = 0."""
        fid = self._tip()
        q, qd = self._q('q', q), self._q('qd', qd)
        pin.forwardKinematics(self._model, self._data, q, qd, self._zero)
        acc = pin.getFrameClassicalAcceleration(self._model, self._data, fid, pin.LOCAL_WORLD_ALIGNED)
        return np.concatenate([acc.linear, acc.angular])

    def __repr__(self) -> str:
        return f'RobotModel(dof={self.dof}, joints={list(self.joint_names)}, tip={self.tip_frame!r})'


# -- YAML description ------------------------------------------------------------------
def resolve_urdf(ref: str) -> str:
    """Resolve `example-robot-data:<path>` to the URDF shipped by that wheel."""
    prefix = 'example-robot-data:'
    if not str(ref).startswith(prefix):
        return str(ref)
    import sys
    rel = str(ref)[len(prefix):]
    for base in sys.path:
        cand = Path(base) / 'cmeel.prefix' / 'share' / 'example-robot-data' / 'robots' / rel
        if cand.is_file():
            return str(cand)
    raise ModelError(f'robot.urdf: {ref!r} not found (is example-robot-data installed?)')


#: Upper bounds of a YAML chain's values: far beyond any arm, short of what overflows the
#: dynamics (a 1e300 kg link passes a finiteness check and makes M(q) inf).
MAX_MASS = 1.0e6          # kg
MAX_LENGTH = 1.0e3        # m, |component| of origins, CGs, the tip, the payload position
MAX_ACCELERATION = 1.0e3  # m/s^2, |component| of gravity
MAX_TORQUE = 1.0e9        # N m, effort limits and friction


def _number(name: str, value: Any, *, positive: bool = False, nonneg: bool = False,
            hi: float = MAX_TORQUE) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f'{name}: expected a number, got {value!r}')
    v = float(value)
    if not np.isfinite(v):
        raise ModelError(f'{name}: must be finite, got {v}')
    if positive and v <= 0:
        raise ModelError(f'{name}: must be > 0, got {v}')
    if nonneg and v < 0:
        raise ModelError(f'{name}: must be >= 0, got {v}')
    if abs(v) > hi:
        raise ModelError(f'{name}: must be at most {hi:g} in magnitude, got {v:g}')
    return v


def _bounded_vector(name: str, value: Any, hi: float) -> np.ndarray:
    v = as_vector(name, value, 3, error=ModelError)
    if np.any(np.abs(v) > hi):
        raise ModelError(f'{name}: each component must be at most {hi:g} in magnitude, got {v.tolist()}')
    return v


def _inertia(name: str, value: Any) -> np.ndarray:
    v = as_vector(name, value, 6, error=ModelError)
    if np.any(np.abs(v) > MAX_MASS * MAX_LENGTH ** 2):
        raise ModelError(f'{name}: each value must be at most {MAX_MASS * MAX_LENGTH ** 2:g} kg m^2 in '
                         'magnitude')
    ixx, iyy, izz, ixy, ixz, iyz = v
    mat = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if np.min(np.linalg.eigvalsh(mat)) <= 0:
        raise ModelError(f'{name}: inertia [ixx, iyy, izz, ixy, ixz, iyz] is not positive definite')
    return mat


def _parse_chain(data: Mapping[str, Any]) -> ChainDescription:
    if not isinstance(data, Mapping):
        raise ModelError('robot: expected a mapping')
    names = data.get('joints')
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(n, str) for n in names):
        raise ModelError('robot.joints: expected a non-empty list of joint names')
    if len(set(names)) != len(names):
        raise ModelError('robot.joints: joint names must be unique')
    specs = []
    for n in names:
        j = data.get(n)
        p = f'robot.{n}'
        if not isinstance(j, Mapping):
            raise ModelError(f'{p}: missing joint description')
        jtype = j.get('type', 'revolute')
        if jtype not in JOINT_TYPES:
            raise ModelError(f'{p}.type: unknown joint type {jtype!r}; expected one of {JOINT_TYPES}')
        axis = as_vector(f'{p}.axis', j.get('axis', [0.0, 0.0, 1.0]), 3, error=ModelError)
        if np.linalg.norm(axis) < 1e-12:
            raise ModelError(f'{p}.axis: zero-length axis')
        if 'mass' not in j:
            raise ModelError(f'{p}.mass: missing')
        specs.append(JointSpec(
            name=n, type=jtype,
            origin=_bounded_vector(f'{p}.origin', j.get('origin', [0.0, 0.0, 0.0]), MAX_LENGTH),
            rpy=as_vector(f'{p}.rpy', j.get('rpy', [0.0, 0.0, 0.0]), 3, error=ModelError),
            axis=axis / np.linalg.norm(axis),
            mass=_number(f'{p}.mass', j['mass'], positive=True, hi=MAX_MASS),
            com=_bounded_vector(f'{p}.com', j.get('com', [0.0, 0.0, 0.0]), MAX_LENGTH),
            inertia=_inertia(f'{p}.inertia', j.get('inertia')) if 'inertia' in j
            else _missing(f'{p}.inertia'),
            friction_viscous=_number(f'{p}.friction_viscous', j.get('friction_viscous', 0.0), nonneg=True),
            friction_coulomb=_number(f'{p}.friction_coulomb', j.get('friction_coulomb', 0.0), nonneg=True),
            effort_limit=_number(f'{p}.effort_limit', j.get('effort_limit', 1e9), positive=True),
        ))
    gravity = _bounded_vector('robot.gravity', data.get('gravity', [0.0, 0.0, -9.81]), MAX_ACCELERATION)
    tip = data.get('tip')
    tip_v = None if tip is None else _bounded_vector('robot.tip', tip, MAX_LENGTH)
    payload = None
    if data.get('payload') is not None:
        pl = data['payload']
        if not isinstance(pl, Mapping):
            raise ModelError('robot.payload: expected {mass, position}')
        pos = pl.get('position', tip)
        if pos is None:
            raise ModelError('robot.payload.position: missing (and no robot.tip to default to)')
        payload = Payload(_number('robot.payload.mass', pl.get('mass'), nonneg=True, hi=MAX_MASS),
                          _bounded_vector('robot.payload.position', pos, MAX_LENGTH))
    smoothing = _number('robot.friction_smoothing', data.get('friction_smoothing', 1e-3), positive=True)
    return ChainDescription(tuple(specs), gravity, tip_v, payload, smoothing)


def chain_friction(desc: ChainDescription) -> _Friction:
    """The joint friction of a YAML chain (also the batched models' F)."""
    return _Friction(np.array([j.friction_viscous for j in desc.joints]),
                     np.array([j.friction_coulomb for j in desc.joints]), desc.friction_smoothing)


def _missing(name: str) -> np.ndarray:
    raise ModelError(f'{name}: missing')

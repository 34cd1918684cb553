"""A URDF for a YAML-chain robot, so that a viewer (Foxglove, RViz) can draw the arm.

A YAML chain (config/lecture_2r.yaml, config/five_axis.yaml) has no URDF of its own; the bags'
/robot_description and the live view need one. `chain_urdf` writes it from the same
ChainDescription that RobotModel.from_description builds Pinocchio's model from: links named
`<joint>_link` after `base_link`, each link's inertial at its CG, the payload and the tip as
fixed links. Pinocchio builds the same model from it (test/test_urdf.py). Each link also gets
a cylinder from its joint to the next joint (or the tip), so that the arm is visible.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

from robot_control.core.model import ChainDescription

__all__ = ['chain_urdf', 'BASE_LINK', 'link_name', 'LinkTransforms']

BASE_LINK = 'base_link'
#: Visual radius of a link's cylinder (m): a tenth of its length, within these bounds.
_RADIUS_BOUNDS = (0.01, 0.05)
#: URDF wants finite limits; a YAML chain states only the effort limit.
_WIDE = 1e9


def link_name(joint: str) -> str:
    """The link a joint moves, as RobotModel.from_description names its body frame."""
    return f'{joint}_link'


def _num(x: float) -> str:
    return repr(float(x))   # the shortest text that reads back as the same double


def _xyz(v: np.ndarray) -> str:
    return ' '.join(_num(x) for x in v)


def _origin(parent: ET.Element, xyz: np.ndarray, rpy: np.ndarray) -> None:
    ET.SubElement(parent, 'origin', xyz=_xyz(xyz), rpy=_xyz(rpy))


def _cylinder(link: ET.Element, to: np.ndarray) -> None:
    """A cylinder from the link's origin to the point `to` (link frame), for the viewer."""
    length = float(np.linalg.norm(to))
    if length < 1e-9:
        return
    z = to / length
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z])
    visual = ET.SubElement(link, 'visual')
    _origin(visual, to / 2.0, pin.rpy.matrixToRpy(rot))
    geometry = ET.SubElement(visual, 'geometry')
    radius = min(max(0.1 * length, _RADIUS_BOUNDS[0]), _RADIUS_BOUNDS[1])
    ET.SubElement(geometry, 'cylinder', radius=_num(radius), length=_num(length))


def chain_urdf(desc: ChainDescription, name: str = 'chain') -> str:
    """The URDF (XML text) of a YAML chain: the same kinematics, masses and inertias."""
    robot = ET.Element('robot', name=name)
    ET.SubElement(robot, 'link', name=BASE_LINK)
    parent = BASE_LINK
    joints = desc.joints
    for i, spec in enumerate(joints):
        child = link_name(spec.name)
        joint = ET.SubElement(robot, 'joint', name=spec.name, type=spec.type)
        _origin(joint, np.asarray(spec.origin, float), np.asarray(spec.rpy, float))
        ET.SubElement(joint, 'parent', link=parent)
        ET.SubElement(joint, 'child', link=child)
        ET.SubElement(joint, 'axis', xyz=_xyz(np.asarray(spec.axis, float)))
        effort = spec.effort_limit if np.isfinite(spec.effort_limit) else _WIDE
        ET.SubElement(joint, 'limit', lower=_num(-_WIDE), upper=_num(_WIDE), effort=_num(effort),
                      velocity=_num(_WIDE))
        link = ET.SubElement(robot, 'link', name=child)
        if spec.mass > 0:
            inertial = ET.SubElement(link, 'inertial')
            _origin(inertial, np.asarray(spec.com, float), np.zeros(3))
            ET.SubElement(inertial, 'mass', value=_num(spec.mass))
            i3 = np.asarray(spec.inertia, float)
            ET.SubElement(inertial, 'inertia', ixx=_num(i3[0, 0]), ixy=_num(i3[0, 1]), ixz=_num(i3[0, 2]),
                          iyy=_num(i3[1, 1]), iyz=_num(i3[1, 2]), izz=_num(i3[2, 2]))
        if i + 1 < len(joints):
            nxt = joints[i + 1]
            # the next joint's origin in this link's frame is its origin (URDF: in the parent frame)
            _cylinder(link, np.asarray(nxt.origin, float))
        elif desc.tip is not None:
            _cylinder(link, np.asarray(desc.tip, float))
        parent = child
    last = parent
    if desc.payload is not None and desc.payload.mass > 0:
        _fixed(robot, 'payload', last, np.asarray(desc.payload.position, float), desc.payload.mass)
    if desc.tip is not None:
        _fixed(robot, 'tip', last, np.asarray(desc.tip, float), 0.0)
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding='unicode') + '\n'


def _fixed(robot: ET.Element, name: str, parent: str, xyz: np.ndarray, mass: float) -> None:
    """A link fixed to `parent` at xyz: a point mass (the payload) or a massless frame (the tip)."""
    joint = ET.SubElement(robot, 'joint', name=f'{name}_joint', type='fixed')
    _origin(joint, xyz, np.zeros(3))
    ET.SubElement(joint, 'parent', link=parent)
    ET.SubElement(joint, 'child', link=name)
    link = ET.SubElement(robot, 'link', name=name)
    if mass > 0:
        inertial = ET.SubElement(link, 'inertial')
        _origin(inertial, np.zeros(3), np.zeros(3))
        ET.SubElement(inertial, 'mass', value=_num(mass))
        ET.SubElement(inertial, 'inertia', ixx='0', ixy='0', ixz='0', iyy='0', iyz='0', izz='0')


class LinkTransforms:
    """Each link's placement in its parent link (a URDF's tree, by Pinocchio's forward kinematics
    of the whole URDF): the transforms robot_state_publisher would put on /tf for a state.

    `of(names, positions)` takes a JointState's joints by name; joints it does not name stay at 0.
    Returns (parent link, link, translation (3,), quaternion x y z w (4,)) per link below the root.
    """

    def __init__(self, urdf: str) -> None:
        self.model = pin.buildModelFromXML(urdf)
        self.data = self.model.createData()
        self.q = pin.neutral(self.model)
        self.index = {self.model.names[j]: self.model.joints[j].idx_q for j in range(1, self.model.njoints)
                      if self.model.joints[j].nq == 1}
        frames = self.model.frames
        self.pairs: list[tuple[int, int]] = []
        for i, frame in enumerate(frames):
            if frame.type != pin.FrameType.BODY:
                continue
            p = frame.parentFrame
            while p > 0 and frames[p].type != pin.FrameType.BODY:
                p = frames[p].parentFrame
            if p > 0 and p != i:
                self.pairs.append((p, i))
        self.names = [(frames[p].name, frames[i].name) for p, i in self.pairs]

    def of(self, names: list[str], positions: np.ndarray) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        for name, x in zip(names, positions, strict=False):
            k = self.index.get(name)
            if k is not None:
                self.q[k] = x
        pin.framesForwardKinematics(self.model, self.data, self.q)
        out = []
        for (p, i), (parent, child) in zip(self.pairs, self.names, strict=True):
            rel = self.data.oMf[p].actInv(self.data.oMf[i])
            out.append((parent, child, rel.translation.copy(), pin.Quaternion(rel.rotation).coeffs().copy()))
        return out

    @property
    def root(self) -> str:
        """The URDF's root link: the frame every transform chain ends in."""
        return self.names[0][0] if self.names else BASE_LINK

    def position(self, frame: str) -> np.ndarray:
        """Frame's origin in the root link, at the positions of the last `of()` call."""
        return np.array(self.data.oMf[self.model.getFrameId(frame)].translation, dtype=float)

    def leaf(self) -> str:
        """'tip' if the URDF has that link (a YAML chain's), else the link deepest in the tree."""
        children = {c for _, c in self.names}
        if 'tip' in children:
            return 'tip'
        parent = dict((c, p) for p, c in self.names)

        def depth(link: str) -> int:
            n = 0
            while link in parent:
                link, n = parent[link], n + 1
            return n
        return max(children, key=depth) if children else self.root

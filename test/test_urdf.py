"""The URDF written for a YAML chain (robot_control.core.urdf): Pinocchio builds the same model
from it as from the chain, payload and tip included, and every moving link has a visual."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from robot_control.core.model import RobotModel
from robot_control.core.urdf import BASE_LINK, chain_urdf, link_name
from robot_control.params.config import build_model, load_params

CONFIG = Path(__file__).resolve().parents[1] / 'config'
TOL = 1e-12


@pytest.fixture(params=['lecture_2r.yaml', 'five_axis.yaml'])
def chain(request: pytest.FixtureRequest) -> RobotModel:
    return build_model(load_params(CONFIG / request.param))


def test_pinocchio_builds_the_same_model_from_the_urdf(chain: RobotModel) -> None:
    assert chain.description is not None and chain.description.payload is not None
    text = chain_urdf(chain.description)
    a = chain._model
    u = RobotModel.from_urdf(text, tip_frame='tip', gravity=a.gravity.linear)._model
    assert list(u.names) == list(a.names)
    for i in range(1, a.njoints):
        ia, iu = a.inertias[i], u.inertias[i]   # the payload merged into the last link's, as appended
        assert abs(ia.mass - iu.mass) <= TOL
        np.testing.assert_allclose(iu.lever, ia.lever, atol=TOL, rtol=0)
        np.testing.assert_allclose(iu.inertia, ia.inertia, atol=TOL, rtol=0)
        np.testing.assert_allclose(u.jointPlacements[i].homogeneous, a.jointPlacements[i].homogeneous,
                                   atol=TOL, rtol=0)
    da, du = a.createData(), u.createData()
    tip_a, tip_u = a.getFrameId('tip'), u.getFrameId('tip')
    rng = np.random.default_rng(7)
    for _ in range(5):   # joint axes: the same motion, the same dynamics, at random states
        q, v = rng.uniform(-3, 3, a.nq), rng.uniform(-2, 2, a.nv)
        np.testing.assert_allclose(pin.crba(u, du, q), pin.crba(a, da, q), atol=TOL, rtol=0)
        np.testing.assert_allclose(pin.rnea(u, du, q, v, v), pin.rnea(a, da, q, v, v), atol=1e-10, rtol=0)
        pin.framesForwardKinematics(a, da, q)
        pin.framesForwardKinematics(u, du, q)
        np.testing.assert_allclose(du.oMf[tip_u].homogeneous, da.oMf[tip_a].homogeneous, atol=TOL, rtol=0)


def test_every_moving_link_has_a_visual_and_the_names_follow_the_chain(chain: RobotModel) -> None:
    assert chain.description is not None
    root = ET.fromstring(chain_urdf(chain.description, name='arm'))
    assert root.get('name') == 'arm'
    links = {e.get('name'): e for e in root.findall('link')}
    moving = [link_name(j) for j in chain.joint_names]
    assert set(links) == {BASE_LINK, *moving, 'payload', 'tip'}
    assert all(links[n].find('visual/geometry/cylinder') is not None for n in moving)
    parents = [e.find('parent').get('link') for e in root.findall('joint') if e.get('type') != 'fixed']
    assert parents == [BASE_LINK, *moving[:-1]]

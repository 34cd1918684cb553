"""Identification (core/identification.py, core/excitation.py, studies/identification.py): the
regressor, base parameters from noiseless data, physical consistency, the excitation case, the
offline loop excitation -> identify -> computed torque, and the refusals of bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from robot_control.core import identification as idn
from robot_control.core.simulate import simulate
from robot_control.core.validation import ConfigError
from robot_control.params.config import (
    build_law,
    build_model,
    build_trajectory,
    estimate_model,
    load_model_file,
    load_params,
)
from robot_control.studies.identification import IdentifyError, identify_bags, write_model_file

REPO = Path(__file__).resolve().parent.parent
LECTURE = REPO / 'config' / 'lecture_2r.yaml'
PANDA = REPO / 'config' / 'panda.yaml'
PERIOD = 5_000_000


@pytest.fixture(scope='module')
def lecture():
    params = load_params(LECTURE)
    true = build_model(params)
    return params, true, true.perturbed(0.10, 0.05)


def random_samples(model, k: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    q, qd, qdd = rng.uniform(-2.0, 2.0, (3, k, model.dof))
    tau = np.array([model.inverse_dynamics(q[i], qd[i], qdd[i]) for i in range(k)])
    return q, qd, qdd, tau


@pytest.mark.parametrize('config', [LECTURE, PANDA, REPO / 'config' / 'five_axis.yaml'])
def test_regressor_times_the_parameters_is_the_inverse_dynamics(config: Path) -> None:
    model = build_model(load_params(config))
    theta = model.dynamic_parameters()
    q, qd, qdd, tau = random_samples(model, 20)
    for k in range(20):
        assert np.allclose(model.regressor(q[k], qd[k], qdd[k]) @ theta, tau[k], rtol=0, atol=1e-9)
    again = model.with_dynamic_parameters(theta)
    assert np.allclose(again.inverse_dynamics(q[0], qd[0], qdd[0]), tau[0], rtol=0, atol=1e-9)


def test_noiseless_data_give_the_exact_base_parameters(lecture) -> None:
    _, true, prior = lecture
    result = idn.identify(prior, *random_samples(true, 400))
    exact = result.base.of(true.dynamic_parameters())
    assert np.linalg.norm(result.base_values - exact) <= 1e-6 * np.linalg.norm(exact)
    # the consistent full set explains the data as well, and stays consistent
    assert np.linalg.norm(result.base.of(result.theta) - exact) <= 1e-5 * np.linalg.norm(exact)
    assert idn.is_physically_consistent(result.theta, true.dof)
    assert np.all(result.residual_rms <= 1e-4 * result.peak_torque)


def test_a_hostile_fit_stays_physically_consistent(lecture) -> None:
    """Torques from a model no arm can have (link 2 of negative mass): the fit is pulled towards
    it, but every pseudo-inertia stays positive definite and the friction non-negative."""
    _, true, prior = lecture
    theta = true.dynamic_parameters()
    theta[10:20] *= -1.0                   # link 2: negative mass and inertia
    theta[20:22] = -5.0                    # negative viscous friction
    hostile = true.with_dynamic_parameters(theta)
    q, qd, qdd, _ = random_samples(true, 200, seed=2)
    tau = np.array([hostile.inverse_dynamics(q[i], qd[i], qdd[i]) for i in range(len(q))])
    result = idn.identify(prior, q, qd, qdd, tau)
    assert not idn.is_physically_consistent(theta, true.dof)
    assert idn.is_physically_consistent(result.theta, true.dof)
    for i in range(true.dof):
        J = pin.PseudoInertia.FromDynamicParameters(result.theta[10 * i:10 * i + 10].copy()).toMatrix()
        assert np.linalg.eigvalsh(J)[0] > 0


@pytest.mark.parametrize('config', [LECTURE, PANDA, REPO / 'config' / 'five_axis.yaml'])
def test_the_excitation_starts_and_ends_at_rest_within_the_limits(config: Path) -> None:
    params = load_params(config)
    model = build_model(params)
    traj = build_trajectory(params, model, 'excitation')
    again = build_trajectory(params, model, 'excitation')
    start = np.asarray(params['trajectory']['cases']['excitation']['points'][:model.dof], float)
    if params['trajectory'].get('units') == 'deg':   # the five-axis file states its points in degrees
        start = np.radians(start)
    for t in (0.0, traj.duration):
        sp = traj.sample(t)
        assert np.allclose(sp.q, start, atol=1e-9) and np.allclose(sp.qd, 0, atol=1e-9)
        assert np.allclose(sp.qdd, 0, atol=1e-9)
    sps = [traj.sample(t) for t in np.linspace(0.0, traj.duration, 1001)]
    q, qd = np.array([s.q for s in sps]), np.array([s.qd for s in sps])
    tau = np.array([model.inverse_dynamics(s.q, s.qd, s.qdd) for s in sps])
    assert np.all(q >= model.position_lower) and np.all(q <= model.position_upper)
    vmax = np.where(np.isfinite(model.velocity_limits), model.velocity_limits, 1.5)
    assert np.all(np.abs(qd) <= vmax + 1e-9)
    assert np.all(np.abs(tau) <= model.effort_limits)
    assert np.isfinite(traj.condition) and traj.condition == again.condition   # seeded
    assert np.array_equal(traj.a, again.a)


def plant_bag(path: Path, joints, q, qd, effort) -> Path:
    """A bag of the plant's JointStates: state k with the effort applied over the step before it."""
    from rosbags.typesys import Stores, get_typestore

    from robot_control.bag import BagWriter
    store = get_typestore(Stores.ROS2_JAZZY)
    ty, js = store.types, 'sensor_msgs/msg/JointState'
    with BagWriter(path, chunk_size=1 << 16, max_chunk_age_s=None) as bag:
        bag.add_topic('/joint_states', js)
        for k in range(len(q)):
            ns = k * PERIOD
            head = ty['std_msgs/msg/Header'](stamp=ty['builtin_interfaces/msg/Time'](
                sec=ns // 10**9, nanosec=ns % 10**9), frame_id='')
            msg = ty[js](header=head, name=list(joints), position=q[k], velocity=qd[k],
                         effort=np.asarray(effort[k], float))
            bag.write('/joint_states', bytes(store.serialize_cdr(msg, js)), 1_000_000 + ns)
    return path


@pytest.fixture(scope='module')
def excitation_run(lecture):
    """The excitation case run offline under computed torque with the +10 %/+5 % prior."""
    params, true, prior = lecture
    traj = build_trajectory(params, true, 'excitation')
    return simulate(true, build_law(params, prior, 'computed_torque'), traj, rate_hz=200.0)


def tracking(params, true, model) -> float:
    out = simulate(true, build_law(params, model, 'computed_torque'), build_trajectory(params, true, 'fast'),
                   rate_hz=200.0)
    return float(np.max(np.linalg.norm(out.tip - out.tip_d, axis=1)))


@pytest.mark.parametrize('noise,smooth,bound', [(0.0, 0, 1.5e-5), (1e-4, 21, 3e-5)])
def test_identify_from_a_bag_then_computed_torque_tracks_near_the_exact_model(
        lecture, excitation_run, tmp_path: Path, noise: float, smooth: int, bound: float) -> None:
    params, true, prior = lecture
    res = excitation_run
    rng = np.random.default_rng(7)
    q = res.q + rng.normal(0.0, noise, res.q.shape)
    qd = res.qd + rng.normal(0.0, 20.0 * noise, res.qd.shape)   # a tacho 20x noisier, in rad/s
    effort = np.vstack([np.zeros((1, 2)), res.tau[:-1]])   # the plant: state k+1 carries tau[k]
    bag = plant_bag(tmp_path / 'bag', true.joint_names, q, qd, effort)
    config = tmp_path / 'prior.yaml'
    doc = yaml.safe_load(LECTURE.read_text())
    doc['/**']['ros__parameters']['controller']['model_error'].update(mass=0.10, com=0.05)
    config.write_text(yaml.safe_dump(doc))
    result, extra = identify_bags([bag], config, window=smooth)
    write_model_file(tmp_path / 'model.yaml', extra['content'])
    model = load_model_file(tmp_path / 'model.yaml', true)
    err = tracking(params, true, model)
    exact, before = tracking(params, true, true), tracking(params, true, prior)
    print(f'noise {noise:g}: tip error prior {before:.3g} m, identified {err:.3g} m, exact {exact:.3g} m')
    assert err <= bound and before > 10 * err
    assert idn.is_physically_consistent(result.theta, true.dof)


def test_the_controller_takes_the_model_file_and_refuses_a_bad_one(lecture, tmp_path: Path) -> None:
    params, true, _ = lecture
    theta = true.dynamic_parameters() * 1.01
    content = {'kind': 'robot_control identified model', 'joints': list(true.joint_names),
               'parameters': dict(zip(idn.parameter_names(true), map(float, theta), strict=True))}
    good = tmp_path / 'good.yaml'
    write_model_file(good, content)
    model = estimate_model({**params, 'controller': {**params['controller'], 'model_file': str(good)}}, true)
    assert np.allclose(model.dynamic_parameters(), theta)
    bad = {'not a model file': {**content, 'kind': 'other'},
           "are not the robot's": {**content, 'joints': ['a', 'b']},
           'parameters: expected': {**content, 'parameters': {'joint1.m': 1.0}},
           'not physically consistent': {**content,
                                         'parameters': {**content['parameters'], 'joint2.m': -1.0}}}
    for needle, doc in bad.items():
        path = tmp_path / 'bad.yaml'
        write_model_file(path, doc)
        with pytest.raises(ConfigError, match=needle) as err:
            load_model_file(path, true)
        assert '\n' not in str(err.value)


def test_bad_bags_are_refused_with_one_line(lecture, excitation_run, tmp_path: Path) -> None:
    _, true, _ = lecture
    res = excitation_run
    effort = np.vstack([np.zeros((1, 2)), res.tau[:-1]])
    cases = {
        'carry no efforts': plant_bag(tmp_path / 'no_effort', true.joint_names, res.q, res.qd,
                                      np.zeros((len(res.q), 0))),
        'a bag of another robot': plant_bag(tmp_path / 'other', ['shoulder', 'elbow'], res.q, res.qd, effort),
        'too few samples': plant_bag(tmp_path / 'short', true.joint_names, res.q[:20], res.qd[:20],
                                     effort[:20]),
        'rank-deficient excitation': plant_bag(   # joint 2 held still: its parameters are not excited
            tmp_path / 'still', true.joint_names, np.c_[res.q[:, :1], np.full(len(res.q), 1.0)],
            np.c_[res.qd[:, :1], np.zeros(len(res.q))], effort),
    }
    for needle, bag in cases.items():
        with pytest.raises(IdentifyError, match=needle) as err:
            identify_bags([bag], LECTURE)
        assert '\n' not in str(err.value), str(err.value)
    with pytest.raises(IdentifyError, match='joints not moved: joint2'):
        identify_bags([cases['rank-deficient excitation']], LECTURE)

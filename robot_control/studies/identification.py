"""`robot-control identify`: the arm's dynamic parameters from the bags of its own runs.

Reads the plant's states and the torque it applied (JointState.effort) from each bag, takes
samples at the middle of every control step (core/identification.py says why), and fits a
physically consistent parameter set near the prior: the controller's model of the params file
(its robot section with controller.model_error). The result is a model file that the
controller takes as its model (`controller.model_file`), and a table of the base parameters.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from robot_control.core.identification import (
    Identification,
    base_parameters,
    identify,
    parameter_names,
    stack_regressor,
    step_midpoints,
)
from robot_control.core.model import RobotModel
from robot_control.core.validation import ConfigError

__all__ = ['IdentifyError', 'identify_bags', 'format_identification', 'MODEL_FILE_KIND']

MODEL_FILE_KIND = 'robot_control identified model'
MIN_SAMPLES_PER_PARAMETER = 3     # at least this many equations (samples x joints) per parameter
STILL = 1e-3                      # rad/s: a joint never faster than this was not excited


class IdentifyError(Exception):
    """One line for the user (exit code 2)."""


def _bag_samples(bag: Path, model: RobotModel, window: int) -> tuple[np.ndarray, ...]:
    from robot_control.results.analysis import load_plant_states
    try:
        st = load_plant_states(bag, model)
    except (ValueError, OSError) as exc:
        raise IdentifyError(str(exc)) from None
    if len(st.stamp_ns) < 3:
        raise IdentifyError(f'{bag}: {len(st.stamp_ns)} states; too few samples')
    steps = np.diff(st.stamp_ns)
    period = int(np.median(steps))
    # effort[k + 1] was applied over the step from state k to state k + 1
    q, qd, qdd, tau = step_midpoints(st.q, st.qd, np.vstack([st.effort[1:], st.effort[-1:]]),
                                     period / 1e9, window)
    keep = steps == period   # a gap (a lost state) is not one step
    return q[keep], qd[keep], qdd[keep], tau[keep]


def _not_excited(model: RobotModel, qd: np.ndarray, W: np.ndarray) -> str:
    """'' when the data determine as many base parameters as a rich motion would; else which
    joints and parameters are missing."""
    rng = np.random.default_rng(0)
    n = model.dof
    lo = np.where(np.isfinite(model.position_lower), model.position_lower, -np.pi)
    hi = np.where(np.isfinite(model.position_upper), model.position_upper, np.pi)
    rich = stack_regressor(model, rng.uniform(lo, hi, (60, n)), rng.uniform(-1.0, 1.0, (60, n)),
                           rng.uniform(-1.0, 1.0, (60, n)))
    want, have = base_parameters(rich), base_parameters(W)
    if have.rank >= want.rank:
        return ''
    names = parameter_names(model)
    still = [j for j, v in zip(model.joint_names, np.max(np.abs(qd), axis=0), strict=True) if v < STILL]
    have_cols = set(have.independent.tolist())
    missing = [names[i] for i in want.independent if i not in have_cols][:8]
    joints = f'joints not moved: {", ".join(still)}; ' if still else ''
    return (f'rank-deficient excitation: {have.rank} of {want.rank} base parameters determined; {joints}'
            f'not excited: {", ".join(missing)}')


def identify_bags(bags: Sequence[str | Path], config: str | Path, window: int = 0,
                  prior_weight: float = 1e-3) -> tuple[Identification, dict[str, Any]]:
    """The identification of the bags' motion, and the model file's content."""
    from robot_control.params.config import build_model, estimate_model, load_params
    try:
        params = load_params(config)
        nominal = build_model(params)
        prior = estimate_model(params, nominal)
    except ConfigError as exc:
        raise IdentifyError(f'--config {config}: {exc}') from None
    if window and (window < 5 or window % 2 == 0):
        raise IdentifyError(f'--smooth: an odd window of at least 5 samples, got {window}')
    parts = [_bag_samples(Path(b), prior, window) for b in bags]
    q, qd, qdd, tau = (np.vstack([p[i] for p in parts]) for i in range(4))
    n = prior.dof
    if len(q) * n < MIN_SAMPLES_PER_PARAMETER * 12 * n:
        raise IdentifyError(f'{len(q)} samples of {n} joints for {12 * n} parameters: too few samples '
                            f'(at least {MIN_SAMPLES_PER_PARAMETER * 12} needed)')
    why = _not_excited(prior, qd, stack_regressor(prior, q, qd, qdd))
    if why:
        raise IdentifyError(why)
    result = identify(prior, q, qd, qdd, tau, prior_weight=prior_weight)
    names = parameter_names(prior)
    content = {
        'kind': MODEL_FILE_KIND,
        'config': str(config),
        'bags': [str(b) for b in bags],
        'joints': list(prior.joint_names),
        'samples': int(len(q)),
        'condition': float(result.condition),
        'residual_rms': [float(x) for x in result.residual_rms],
        'peak_torque': [float(x) for x in result.peak_torque],
        'parameters': {k: float(v) for k, v in zip(names, result.theta, strict=True)},
    }
    return result, {'content': content, 'prior': prior, 'nominal': nominal}


def write_model_file(path: str | Path, content: dict[str, Any]) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(yaml.safe_dump(content, sort_keys=False))


def format_identification(result: Identification, prior: RobotModel, nominal: RobotModel) -> str:
    """The base parameters (named by their leading parameter): prior, identified, params file."""
    names = parameter_names(prior)
    b = result.base
    rows = [('base parameter', 'prior', 'identified', 'params file')]
    # identified: the consistent set's (the model file's); the data-only least squares may differ
    # from it in the last digits, or below 0 for a friction the data leave at about 0
    for k, (p, i, t) in enumerate(zip(b.of(prior.dynamic_parameters()), b.of(result.theta),
                                      b.of(nominal.dynamic_parameters()), strict=True)):
        extra = int(np.sum(np.abs(b.combination[k]) > 1e-12))
        label = names[b.independent[k]] + (f' (+{extra} more)' if extra else '')
        rows.append((label, f'{p:.6g}', f'{i:.6g}', f'{t:.6g}'))
    width = [max(len(r[c]) for r in rows) for c in range(4)]
    out = ['  '.join(r[c].ljust(width[c]) for c in range(4)).rstrip() for r in rows]
    out.insert(1, '  '.join('-' * w for w in width))
    pct = 100.0 * result.residual_rms / np.maximum(result.peak_torque, 1e-12)
    out.append('')
    out.append('torque residual RMS: ' + ', '.join(
        f'{j} {r:.3g} N m ({p:.2f} % of peak {pk:.4g})' for j, r, p, pk in
        zip(prior.joint_names, result.residual_rms, pct, result.peak_torque, strict=True)))
    out.append(f'condition number of the base regressor: {result.condition:.3g}; '
               f'{b.rank} base parameters of {len(names)}')
    return '\n'.join(out)

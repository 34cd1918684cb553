"""robot_control.studies.plotting on synthetic runs: files written, log scale with exact zeros, no tip."""
from __future__ import annotations

import numpy as np
import pytest

from robot_control.results.analysis import RunData
from robot_control.studies.plotting import (
    LINK2_ASSUMED,
    context_text,
    mode_text,
    plot_error_comparison,
    plot_joint_angles,
    plot_joint_errors,
    plot_runs,
    plot_tip_errors,
    plot_tip_paths,
    plot_torques,
)

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def synthetic(label: str, scale: float, tip: bool = True, n: int = 401, dof: int = 2) -> RunData:
    t = np.linspace(0.0, 2.0, n)
    q_d = np.stack([np.sin(t + j) for j in range(dof)], axis=1)
    e = scale * np.stack([np.sin(3 * t) * (j + 1) for j in range(dof)], axis=1)   # e[0] == 0 exactly
    q = q_d - e
    tau = 100.0 * np.stack([np.cos(t * (j + 1)) for j in range(dof)], axis=1)
    tips = None
    if tip:
        fk = lambda x: np.stack([np.cos(x[:, 0]) + np.cos(x[:, 0] + x[:, 1]),  # noqa: E731
                                 np.sin(x[:, 0]) + np.sin(x[:, 0] + x[:, 1]), np.zeros(len(x))], axis=1)
        tips = (fk(q), fk(q_d))
    return RunData(t, q, np.zeros_like(q), q_d, tau, [f'joint{j + 1}' for j in range(dof)],
                   tips[0] if tips else None, tips[1] if tips else None, label=label)


def is_png(path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize('log', [False, True])
def test_each_figure(tmp_path, log):
    runs = [synthetic('PD', 1e-2), synthetic('feed-forward', 1e-15)]
    ctx = context_text('sampled')
    paths = (plot_joint_errors(runs, tmp_path, log=log, title='t', context=ctx)
             + plot_tip_errors(runs, tmp_path, log=log, title='t', context=ctx)
             + plot_torques(runs, tmp_path, title='t', context=ctx)
             + plot_joint_angles(runs, tmp_path, title='t', context=ctx)
             + plot_error_comparison(runs, tmp_path, log=log, context=ctx))
    assert [p.name for p in paths] == ['joint_errors.png', 'tip_errors.png', 'torques.png',
                                       'joint_angles.png',
                                       'error_comparison.png']
    assert all(is_png(p) for p in paths)


def test_plot_runs_names_and_styles(tmp_path):
    runs = [synthetic('a', 1e-3), synthetic('b', 1e-6)]
    styles = [{'color': 'tab:red'}, {'color': 'tab:blue', 'linestyle': '--'}]
    paths = plot_runs(runs, tmp_path / 'sub', log=True, prefix='pd_fast_sampled', styles=styles)
    assert sorted(p.name for p in paths) == sorted(f'pd_fast_sampled_{w}.png' for w in
                                                   ('joint_errors', 'tip_errors', 'torques', 'joint_angles'))
    assert all(is_png(p) for p in paths)


def test_without_tip(tmp_path):
    runs = [synthetic('bag', 1e-2, tip=False, dof=5)]
    assert plot_tip_errors(runs, tmp_path) == []
    paths = plot_runs(runs, tmp_path, log=True)
    assert sorted(p.name for p in paths) == ['joint_angles.png', 'joint_errors.png', 'torques.png']
    assert all(is_png(p) for p in paths)
    assert is_png(plot_error_comparison(runs, tmp_path)[0])


def test_all_zero_error_on_log_scale(tmp_path):
    run = synthetic('exact', 0.0)
    assert all(is_png(p) for p in plot_runs([run], tmp_path, log=True))


def test_no_runs(tmp_path):
    with pytest.raises(ValueError, match='no runs'):
        plot_joint_errors([], tmp_path)


def test_title_context():
    assert mode_text('sampled') == 'sampled 200 Hz ZOH'
    assert 'continuous' in mode_text('continuous')
    assert context_text('continuous') == f"{mode_text('continuous')}; {LINK2_ASSUMED}"
    assert context_text('stack', None, 100.0) == 'ROS 2 stack, sampled 100 Hz ZOH'
    assert LINK2_ASSUMED == 'link 2 assumed'


@pytest.mark.parametrize('spatial', [False, True])
def test_tip_paths_in_the_plane_or_in_3d(tmp_path, spatial):
    runs = [synthetic('PD', 1e-2), synthetic('computed torque', 1e-6)]
    if spatial:   # lift the tips off the plane: the figure becomes 3D
        for r in runs:
            r.tip[:, 2] = 0.1 * np.sin(r.t)
            r.tip_d[:, 2] = 0.1 * np.sin(r.t)
    from matplotlib import pyplot as plt
    before = set(plt.get_fignums())
    [path] = plot_tip_paths(runs, tmp_path, title='t', context=context_text('sampled'))
    assert path.name == 'tip_paths.png' and is_png(path)
    assert set(plt.get_fignums()) == before   # closed once written
    assert plot_tip_paths([synthetic('no tip', 1e-3, tip=False)], tmp_path) == []

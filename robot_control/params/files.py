"""Params files as data: finding, reading and merging them, and typed access to their values.

Light on purpose (no Pinocchio, no control laws): the schema and every node load it, and a
node that builds no model (the recorder) should not pay for one. params/config.py builds the
core's objects from what this module reads.
"""
from __future__ import annotations

import copy
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from robot_control.core.validation import ConfigError

__all__ = ['package_config_file', 'resolve_params_file', 'read_params_file', 'load_params', 'merge_params',
           'with_changes', 'flatten', 'unflatten', 'param', 'float_list']


def package_config_file(name: str) -> Path:
    """``config/<name>`` of this package: the source tree next to it, ``<sys.prefix>/share/
    robot_control/config`` (pip install), then ``<prefix>/share/robot_control/config`` for each
    prefix in ``AMENT_PREFIX_PATH`` (colcon install). FileNotFoundError if none has it."""
    rel = Path('share', 'robot_control', 'config', name)
    candidates = [Path(__file__).resolve().parents[2] / 'config' / name, Path(sys.prefix) / rel]
    candidates += [Path(prefix) / rel for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                   if prefix]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f'{name} not found; looked in: ' + ', '.join(str(c) for c in candidates))


def resolve_params_file(path: str | Path) -> Path:
    """Where a params file argument points: the path as given (relative to the caller's folder),
    else, for a bare name such as ``lecture_2r.yaml``, the package's own ``config/`` (one-line
    ConfigError otherwise, and for a directory or anything that is not a regular file)."""
    given = Path(path)
    if given.is_dir():
        raise ConfigError(f'params file {str(given)!r} is a directory, not a params file')
    if given.is_file():
        return given
    if given.exists():
        raise ConfigError(f'params file {str(given)!r} is not a regular file')
    if given.parent == Path('.') and given.name:
        try:
            return package_config_file(given.name)
        except FileNotFoundError:
            pass
        raise ConfigError(f"params file {str(given)!r} does not exist here nor in the package's config/")
    raise ConfigError(f'params file {str(given)!r} does not exist')


def read_params_file(path: str | Path) -> Any:
    """A params file's YAML document, read once (one-line ConfigError: missing file, invalid YAML)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f'params file {str(path)!r} does not exist')
    try:
        return yaml.load(path.read_text(), Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        problem = getattr(exc, 'problem', None)   # e.g. libyaml's 'exceeded maximum nesting depth'
        raise ConfigError(f'params file {str(path)!r}: invalid YAML{where}'
                          + (f' ({problem})' if problem else '')) from None


def load_params(source: str | Path | Mapping[str, Any], node_name: str | None = None) -> dict[str, Any]:
    """The parameters for `node_name` (merged over `/**`), as a nested dict."""
    data: Any = dict(source) if isinstance(source, Mapping) else read_params_file(source)
    if not isinstance(data, dict):
        raise ConfigError('params file: expected a mapping at the top level')
    if 'ros__parameters' in data:
        return dict(data['ros__parameters'] or {})
    blocks = {k: v for k, v in data.items() if isinstance(v, dict) and 'ros__parameters' in v}
    if not blocks:
        return data  # already a parameters mapping
    merged: dict[str, Any] = {}
    for key in ('/**', '**'):
        merge_params(merged, (blocks.get(key) or {}).get('ros__parameters') or {})
    if node_name is not None:
        for key in (node_name, '/' + node_name.lstrip('/')):
            merge_params(merged, (blocks.get(key) or {}).get('ros__parameters') or {})
    return merged


def merge_params(into: dict[str, Any], new: Mapping[str, Any]) -> None:
    """Deep-merge `new` into `into`, as later params files override earlier ones."""
    for k, v in new.items():
        if isinstance(v, Mapping) and isinstance(into.get(k), dict):
            merge_params(into[k], v)
        else:
            into[k] = dict(v) if isinstance(v, Mapping) else v


def with_changes(params: Mapping[str, Any], dotted: Mapping[str, Any]) -> dict[str, Any]:
    """A deep copy of the nested `params` with the dotted `changes` merged in; `params` is untouched."""
    out = copy.deepcopy(dict(params))
    merge_params(out, unflatten(dotted))
    return out


def flatten(params: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested mapping to ROS-style dotted names."""
    out: dict[str, Any] = {}
    for k, v in params.items():
        name = f'{prefix}{k}'
        if isinstance(v, Mapping):
            out.update(flatten(v, name + '.'))
        else:
            out[name] = v
    return out


def unflatten(dotted: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, v in dotted.items():
        node = out
        *parents, leaf = name.split('.')
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def param(params: Mapping[str, Any], name: str, default: Any = ...,
          kind: type | tuple[type, ...] | None = None) -> Any:
    """A dotted parameter from a nested mapping, type-checked, or a ConfigError naming it."""
    node: Any = params
    for part in name.split('.'):
        if not isinstance(node, Mapping) or part not in node:
            if default is ...:
                raise ConfigError(f'{name}: missing parameter')
            return default
        node = node[part]
    if kind is not None:
        ok = isinstance(node, kind) and not (isinstance(node, bool) and bool not in _as_tuple(kind))
        if not ok:
            raise ConfigError(f'{name}: expected {_kind_name(kind)}, got {node!r}')
    return node


def _as_tuple(kind: type | tuple[type, ...]) -> tuple[type, ...]:
    return kind if isinstance(kind, tuple) else (kind,)


def _kind_name(kind: type | tuple[type, ...]) -> str:
    return ' or '.join(k.__name__ for k in _as_tuple(kind))


def float_list(params: Mapping[str, Any], name: str, n: int | None = None, default: Any = ...) -> np.ndarray:
    v = param(params, name, default)
    if v is None:
        raise ConfigError(f'{name}: missing parameter')
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f'{name}: expected a list of numbers, got {v!r}') from None
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        raise ConfigError(f'{name}: expected {n if n is not None else "a list of"} numbers, got {v!r}')
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f'{name}: contains NaN or inf')
    return arr


def int_list(params: Mapping[str, Any], name: str, default: Any) -> list[int]:
    arr = float_list(params, name, default=default)
    if not np.all(arr == np.round(arr)):
        raise ConfigError(f'{name}: expected whole numbers, got {arr.tolist()}')
    return [int(a) for a in arr]

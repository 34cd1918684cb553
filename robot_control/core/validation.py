"""Input checks shared by the core: one clear error that names the offending argument."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ['ModelError', 'ConfigError', 'as_vector']


#: No log or error line is longer than this (a 10^6-name JointState once made a 10.9 MB line;
#: a 200k-character unknown key, a 200k-character error).
MAX_LINE = 2000


def capped(text: str, limit: int = MAX_LINE) -> str:
    """text, cut to `limit` characters with a note of how much was cut."""
    if len(text) <= limit:
        return text
    return f'{text[:limit]}... ({len(text) - limit} more characters)'


class _CappedError(ValueError):
    """An input error whose message is capped: it can quote what the user gave."""

    def __init__(self, message: object = '') -> None:
        super().__init__(capped(str(message)))


class ModelError(_CappedError):
    """A robot description (YAML or URDF) is missing a value or is not physical."""


class ConfigError(_CappedError):
    """A parameter or YAML file is invalid; the message names the parameter."""


def as_vector(name: str, value: Any, n: int, error: type[ValueError] = ValueError) -> np.ndarray:
    """`value` as a finite float vector of length n, or `error` naming `name`."""
    if type(value) is np.ndarray and value.shape == (n,) and value.dtype == np.float64:
        # hot path (control loop): one reduction; a non-finite sum may be overflow, so re-check
        if math.isfinite(value.sum()) or np.all(np.isfinite(value)):
            return value
        raise error(f'{name}: contains NaN or inf')
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise error(f'{name}: expected {n} numbers, got {value!r}') from None
    if v.shape != (n,):
        raise error(f'{name}: expected length {n}, got shape {v.shape}')
    if not np.all(np.isfinite(v)):
        raise error(f'{name}: contains NaN or inf')
    return v

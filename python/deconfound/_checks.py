"""Checks of the arguments a user passes, so that a wrong type or range is a
``deconfound.Error`` naming the argument, not a conversion error from the bindings."""

from __future__ import annotations

import numpy as np

from ._native import Error

SEED_MAX = 2**64 - 1


def integer(name: str, value, lo: int, hi: int) -> int:
    """``value`` as an int in ``lo..=hi`` (bools are refused: ``True`` is no horizon)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise Error(f"{name} {value!r} must be an integer")
    if not lo <= int(value) <= hi:
        raise Error(f"{name} {int(value)} must lie between {lo} and {hi}")
    return int(value)


def optional_integer(name: str, value, lo: int, hi: int) -> int | None:
    return None if value is None else integer(name, value, lo, hi)


def optional_real(name: str, value) -> float | None:
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise Error(f"{name} {value!r} must be a number")
    return float(value)


def text(name: str, value, choices: str) -> str:
    if not isinstance(value, str):
        raise Error(f"{name} {value!r}: choose one of {choices}")
    return value


def optional_text(name: str, value, choices: str) -> str | None:
    return None if value is None else text(name, value, choices)


def flag(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise Error(f"{name} {value!r} must be True or False")
    return bool(value)


def numbers(what: str, value) -> np.ndarray:
    """``value`` as a float64 array, refusing None, strings, booleans and complex numbers."""
    if value is None:
        raise Error(f"{what}: got None")
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as e:
        raise Error(f"{what}: not an array of numbers ({e})") from None
    if a.dtype.kind not in "iuf":
        raise Error(f"{what}: must be real numbers, got an array of dtype {a.dtype}")
    return a.astype(np.float64)

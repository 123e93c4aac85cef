"""Range checks of the env's parameter groups (each group's `check()` calls them on its own fields):
a ValueError that names the field, what it expects and what it got, before any work."""

from __future__ import annotations

import dataclasses
import math
import numbers


def need(group, name: str, ok: bool, expected: str) -> None:
    """ValueError `name: expected ..., got ...` unless `ok`."""
    if not ok:
        raise ValueError(f"{name}: expected {expected}, got {getattr(group, name)!r}")


def number(value) -> bool:
    """A finite int or float (a bool is not a number here)."""
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def fields(group, *, pairs=(), skip=(), positive=(), non_negative=(), fractions=()) -> None:
    """Every field of `group` a finite number, or for `pairs` a (low, high) pair of them (fields in
    `skip` are checked by their group); then the named fields positive, >= 0 or in [0, 1]."""
    for f in dataclasses.fields(group):
        value = getattr(group, f.name)
        if f.name in skip:
            continue
        if f.name in pairs:
            ok = isinstance(value, (tuple, list)) and len(value) == 2 and all(map(number, value))
            need(group, f.name, ok and value[0] <= value[1], "a (low, high) pair of numbers")
        else:
            need(group, f.name, number(value), "a finite number")
    for name in positive:
        need(group, name, getattr(group, name) > 0, "a positive number")
    for name in non_negative:
        need(group, name, getattr(group, name) >= 0, "a number >= 0")
    for name in fractions:
        need(group, name, 0 <= getattr(group, name) <= 1, "a number in [0, 1]")


def counts(**values) -> tuple[int, ...]:
    """The positive integers `values` (NumPy's too) as Python ints, in order; ValueError naming
    the first that is not one."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return tuple(int(v) for v in values.values())

"""Checks for plain (JSON) data read back from files we do not trust: checkpoints.

Each check returns the value or raises DataError naming where the value sits (a path such as
`master.values.robot.x`) and what it is. Nothing here evaluates or imports anything named by
the data: JSON gives dicts, lists, str, int, float, bool and None, and these checks only
compare them with what is expected.
"""
from __future__ import annotations

import math


class DataError(ValueError):
    """Plain data that does not have the expected shape; the message names the field."""


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(value, where: str, finite: bool = False) -> float:
    """A JSON number (int or float, not bool); finite if asked."""
    if not is_number(value) or (finite and not math.isfinite(value)):
        raise DataError("%s = %s: must be a %snumber" % (where, _show(value), "finite " if finite else ""))
    return value


def real(value, where: str) -> float:
    """A float as we wrote it (json writes every float with a point or exponent, or NaN/Infinity)."""
    if not isinstance(value, float):
        raise DataError("%s = %s: must be a float" % (where, _show(value)))
    return value


def integer(value, where: str, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        raise DataError("%s = %s: must be an integer%s" % (where, _show(value),
                                                           "" if minimum is None else " >= %d" % minimum))
    return value


def boolean(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise DataError("%s = %s: must be true or false" % (where, _show(value)))
    return value


def string(value, where: str) -> str:
    if not isinstance(value, str):
        raise DataError("%s = %s: must be a string" % (where, _show(value)))
    return value


def table(value, where: str, keys=None) -> dict:
    """A JSON object; with `keys`, exactly these keys (the first missing or unknown is named)."""
    if not isinstance(value, dict):
        raise DataError("%s = %s: must be an object" % (where, _show(value)))
    if keys is not None:
        keys = list(keys)
        for k in keys:
            if k not in value:
                raise DataError("%s: missing field %r" % (where, k))
        for k in value:
            if k not in keys:
                raise DataError("%s: unknown field %r" % (where, k))
    return value


def array(value, where: str, length: int | None = None) -> list:
    if not isinstance(value, list):
        raise DataError("%s = %s: must be an array" % (where, _show(value)))
    if length is not None and len(value) != length:
        raise DataError("%s: has %d items, expected %d" % (where, len(value), length))
    return value


def fmi_boolean(value, where: str):
    """An FMI Boolean as fmpy reads it: 0 or 1 (fmi2Boolean is an int), or true/false."""
    if not (isinstance(value, bool) or (isinstance(value, int) and value in (0, 1))):
        raise DataError("%s = %s: must be a Boolean (0, 1, true or false)" % (where, _show(value)))
    return value


def of_type(value, vtype: str, where: str):
    """A value of an FMI variable type ("Real", "Integer", "Boolean", "String") as fmpy gives it."""
    check = {"Real": number, "Integer": integer, "Boolean": fmi_boolean, "String": string}.get(vtype)
    if check is None:
        raise DataError("%s: variable type %r cannot be checked" % (where, vtype))
    return check(value, where)


def same_shape(value, reference, where: str, depth: int = 4) -> None:
    """`value` has the shape of `reference` (data of the same kind, e.g. an FMU state taken
    from a fresh instance): objects with the same keys, numbers where numbers are, int, bool
    and str likewise, lists item by item like the reference's first item (or position by
    position where the reference's items differ in kind). A reference None (a field that is
    empty at the start) or an empty list says nothing about the value; below `depth` levels
    only JSON-ness is known."""
    if reference is None or depth <= 0:
        return
    if isinstance(reference, bool):
        boolean(value, where)
    elif isinstance(reference, int):
        integer(value, where)
    elif isinstance(reference, float):
        number(value, where)
    elif isinstance(reference, str):
        string(value, where)
    elif isinstance(reference, dict):
        table(value, where, keys=reference.keys())
        for k, ref in reference.items():
            same_shape(value[k], ref, "%s.%s" % (where, k), depth - 1)
    elif isinstance(reference, list):
        array(value, where)
        if not reference:
            return
        kinds = {_kind(r) for r in reference}
        if len(kinds) == 1:
            for i, v in enumerate(value):
                same_shape(v, reference[0], "%s[%d]" % (where, i), depth - 1)
        else:
            array(value, where, len(reference))
            for i, (v, ref) in enumerate(zip(value, reference)):
                same_shape(v, ref, "%s[%d]" % (where, i), depth - 1)


def _kind(v) -> str:
    if isinstance(v, bool):
        return "bool"
    if is_number(v):
        return "number"
    return type(v).__name__

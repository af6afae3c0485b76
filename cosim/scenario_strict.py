"""Strict scalars for scenario sections: TOML has types, and a scenario keeps them.

pydantic's lax mode reads ``count = "3"`` as 3, ``count = true`` as 1 and ``fdi = 1`` as true;
each of those is a mistake in the file, so every section refuses text or a flag where a number
is due, and anything but ``true``/``false`` where a flag is (:func:`check_scalar`).
"""

from __future__ import annotations

import types
from typing import Any, Union, get_args, get_origin


def _kinds(annotation: Any) -> set[type]:
    """The scalar types among ``int``, ``float``, ``bool`` an annotation admits (through
    ``X | None``); none if it admits text too (``int | str``: a PRN or a name)."""
    if get_origin(annotation) in (Union, types.UnionType):
        args = get_args(annotation)
        return set() if str in args else {k for a in args for k in _kinds(a)}
    return {annotation} & {int, float, bool}


def check_scalar(annotation: Any, value: Any) -> Any:
    """``value`` if its TOML type fits a scalar ``annotation``; else ValueError saying what is
    due. Annotations that are not plain scalars pass through (their own validation applies)."""
    kinds = _kinds(annotation)
    if not kinds or value is None:
        return value
    if kinds == {bool}:
        if not isinstance(value, bool):
            raise ValueError("must be true or false")
    elif isinstance(value, bool | str):
        raise ValueError("must be a number" if float in kinds else "must be a whole number")
    return value

"""The part of Cython's pure-Python mode the kernels (:data:`fmus.KERNELS`) use, for interpreters without Cython.

A kernel imports ``cython``; where that fails (an FMU running on a host Python that has no Cython, under
a version its compiled extension does not match) it takes this module instead. Like Cython's own
``Shadow`` module it makes the declarations no-ops, with one visible effect kept identical: a declared
value is converted to its type (``declare(double, 1)`` is ``1.0``), so the numbers do not depend on
which of the two is installed. The compiler never sees this module: Cython drops the ``except`` branch
of the kernels' ``try: import cython``.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["Py_ssize_t", "bint", "cast", "ccall", "cclass", "cfunc", "compiled", "declare", "double", "int",
           "locals"]

_T = TypeVar("_T")
_UNSET = object()

#: the kernels branch on it: interpreted here, whatever the host has installed
compiled = False

# The C types, as the Python types their values take in pure mode (Cython's Shadow does the same).
double = float
int = int  # noqa: A001, PLW0127 - the C type ``int`` has the name of the Python one it maps to
bint = bool
Py_ssize_t = int


def cast(t: Callable[[Any], _T], value: Any) -> _T:
    """``value`` converted to type ``t``."""
    return t(value)


def declare(t: Callable[..., _T], value: Any = _UNSET, **_attributes: Any) -> _T:
    """A declared variable's pure-mode value: ``value`` as type ``t``, or ``t()`` (``visibility`` and other
    attributes matter to the compiler only)."""
    return t() if value is _UNSET else t(value)


def _unchanged(obj: _T) -> _T:
    return obj


cclass = ccall = cfunc = _unchanged


def locals(**_types: Any) -> Callable[[_T], _T]:  # noqa: A001 - the name of Cython's decorator
    """Cython's ``@cython.locals(x=double, ...)``: types for the compiler, nothing at run time."""
    return _unchanged

"""What pythonfmu 0.7.0's C++ layer gets wrong with reference counts, and how each is balanced.

pythonfmu's binary calls the slave through the Python C API; these are the places where it releases
references it does not own or keeps references it never releases. Each fix is an exact C-level
compensation (``Py_IncRef``/``Py_DecRef`` of the C API, through ctypes), never a Python container of the
objects: a container would release its entries once more when it is freed -- at interpreter exit, when
module namespaces are cleared -- which freed the slave class and instances still in use (heap corruption
at exit, ``corrupted double-linked list``; found with valgrind, see docs/errors.md).

1. ``findClass`` (fmi2Instantiate) Py_DECREFs the borrowed module dict of the FMU script (upstream
   issue #228): :func:`balance_find_class`.
2. ``handle_py_exception`` (any call that raised) runs ``cleanPyObject()``, which Py_DECREFs the slave,
   its class and its log queue and keeps using them (came with the fix of upstream issue #68; no issue
   of its own): :func:`restore_references`.
3. ``clearLogBuffer`` (after every call) keeps a reference to the text, category and status of every
   message it forwards (no issue of its own; #229 reports the FMUs' leaks): :func:`release_drained`.
4. Its static ``std::shared_ptr<PyState>`` is destroyed twice when the library goes away (upstream
   issue #229, the invalid read in ``finalizePythonInterpreter``): fixed in C, by the launcher
   (``native/launcher.c``), which empties it first.

Still open in pythonfmu (no effect on the refcounts above): ``clearLogBuffer`` reads the messages with a
Python exception pending, which loses the exception (its line says ``unknown error``) and may run the
host's logger callback with the exception set.
"""
from __future__ import annotations

import ctypes
import sys
from typing import Any

import pythonfmu

__all__ = ["PYTHONFMU_VERSION", "balance_find_class", "restore_references", "release_drained"]

#: the pythonfmu release whose binary these compensations match (pinned in pyproject.toml): with any
#: other, an exact compensation may become a double release, so the slave refuses to load
PYTHONFMU_VERSION = "0.7.0"
if pythonfmu.__version__ != PYTHONFMU_VERSION:
    raise ImportError(f"fmus.fmi.pythonfmu_fixes balances the reference counts of pythonfmu "
                      f"{PYTHONFMU_VERSION}'s binary; pythonfmu {pythonfmu.__version__} is installed")

#: Py_IncRef of the C API: a reference that only pythonfmu's own later Py_DECREF gives back
_incref = ctypes.pythonapi.Py_IncRef
_incref.argtypes, _incref.restype = [ctypes.py_object], None
#: Py_DecRef of the C API: returns a reference that pythonfmu took and never gives back
_decref = ctypes.pythonapi.Py_DecRef
_decref.argtypes, _decref.restype = [ctypes.py_object], None


def balance_find_class(cls: type) -> None:
    """Call from ``__init_subclass__`` of the slave class: balances findClass's Py_DECREF (#228).

    ``findClass`` re-executes the FMU script in its module's ``__dict__``, with a fresh dict as locals,
    then Py_DECREFs that module dict, a borrowed reference: the dict would be freed while the module
    still uses it and the next instantiation in the process crash. Each such execution of the script's
    class statement lands here first; one Py_IncRef balances that Py_DECREF. The plain import of the
    script (its locals are its globals) is not followed by one.
    """
    module = sys.modules.get(cls.__module__)
    frame = sys._getframe(1)  # up through __init_subclass__ and the metaclass to the script's own code
    while frame is not None and frame.f_code.co_name != "<module>":
        frame = frame.f_back
    if (module is not None and frame is not None and frame.f_globals is module.__dict__
            and frame.f_locals is not frame.f_globals):
        _incref(module.__dict__)


def restore_references(slave: Any) -> None:
    """Call before raising out of an FMI entry point: gives back what ``cleanPyObject()`` takes.

    One Py_IncRef of the slave, its class and its log queue makes each count right again; the slave is
    then freed by its fmi2FreeInstance as it should be.
    """
    for obj in (slave, type(slave), slave.log_queue):
        _incref(obj)


def release_drained(handed: list, queue: list) -> None:
    """Return the references ``clearLogBuffer`` kept from the messages it forwarded.

    It takes the ``msg``, ``category`` and ``status`` attributes of each queued message with
    PyObject_GetAttr, a new reference each, never released (every message text stayed in memory: about
    190 B per refused call). It then removes the messages it read from the front of the queue, and
    nothing else removes any, so the messages ``handed`` to the queue (in order) that are no longer in it
    are exactly those it read, once each.
    """
    drained = len(handed) - len(queue)
    if drained > 0:
        for msg in handed[:drained]:
            for value in (msg.msg, msg.category, msg.status):
                _decref(value)
        del handed[:drained]

"""The FMU state: what ``fmi2GetFMUstate`` captures, what ``fmi2SetFMUstate`` accepts, and its bytes.

A state holds everything a bit-identical rerun needs: the model name, the call-sequence phase (its
label), the start time, the expected next communication point, why a failed instance failed, the
parameter values and the core's ``get_state()`` (every attribute, random generators and nested
law/filter objects included). Serialized, it is a versioned header naming the model plus a pickle, read
back by an unpickler that only accepts classes from this package and a few standard ones.
"""
from __future__ import annotations

import copy
import io
import pickle
from typing import Any

__all__ = ["STATE_MAGIC", "snapshot", "invalid", "to_bytes", "from_bytes"]

#: header of a serialized FMU state; the model name and a newline follow, then the pickle
STATE_MAGIC = b"SARC-FMU-STATE/1\n"
#: what a serialized state may refer to besides this package's own classes
_STATE_GLOBALS = frozenset({
    ("random", "Random"), ("types", "SimpleNamespace"), ("collections", "OrderedDict"),
    ("collections", "deque"), ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"),
    ("builtins", "range"), ("builtins", "slice"), ("builtins", "bytearray"), ("builtins", "object"),
    ("copyreg", "_reconstructor"),
})


class _StateUnpickler(pickle.Unpickler):
    # a state comes from a host; it must not be able to name arbitrary callables
    def find_class(self, module, name):
        if module == "fmus" or module.startswith("fmus.") or (module, name) in _STATE_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"serialized FMU state refers to {module}.{name}, which no state of "
                                     "this FMU contains")


def snapshot(model: str, phase: str, t0: float, t_next: float, failure: str, params: dict,
             core_state: Any) -> dict:
    """The state of an instance of FMU ``model`` (``phase``: the phase's label)."""
    return {"model": model, "phase": phase, "t0": t0, "t_next": t_next, "failure": failure,
            "params": copy.deepcopy(params), "core": core_state}


def invalid(state: Any, model: str) -> str | None:
    """Why ``state`` cannot be set on an instance of FMU ``model``, or None."""
    if isinstance(state, dict) and "invalid" in state:
        return f"fmi2SetFMUstate: {state['invalid']}"
    if not isinstance(state, dict) or state.get("model") != model or "core" not in state:
        found = state.get("model") if isinstance(state, dict) else type(state).__name__
        return f"fmi2SetFMUstate: not a state of FMU '{model}' (got {found!r})"
    return None


def to_bytes(model: str, state: dict) -> bytes:
    """The serialized state; never raises (pythonfmu calls it on the class, see the slave).

    A state that cannot be written becomes a marker that :func:`from_bytes` turns into a refusal.
    """
    head = STATE_MAGIC + model.encode() + b"\n"
    try:
        return head + pickle.dumps(state, pickle.HIGHEST_PROTOCOL)
    except Exception as err:  # noqa: BLE001
        return head + b"!" + f"the state could not be serialized: {type(err).__name__}: {err}".encode()


def from_bytes(model: str, data: bytes) -> dict:
    """The state in ``data``, or ``{"invalid": reason}`` (refused by fmi2SetFMUstate); never raises."""
    if not data.startswith(STATE_MAGIC):
        return {"invalid": f"the {len(data)} bytes given to fmi2DeSerializeFMUstate are not a serialized "
                           f"state of FMU '{model}' (bad header)"}
    name, _, body = data[len(STATE_MAGIC):].partition(b"\n")
    if name != model.encode():
        return {"invalid": f"the serialized state is one of FMU {name.decode(errors='replace')!r}, not "
                           f"{model!r}"}
    if body.startswith(b"!"):
        return {"invalid": body[1:].decode(errors="replace")}
    try:
        return _StateUnpickler(io.BytesIO(body)).load()
    except Exception as err:  # noqa: BLE001
        return {"invalid": f"the serialized state is damaged: {type(err).__name__}: {err}"}

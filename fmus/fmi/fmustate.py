"""The FMU state: what ``fmi2GetFMUstate`` captures, what ``fmi2SetFMUstate`` accepts, and its bytes.

A state holds everything a bit-identical rerun needs: the call-sequence phase (its label), the start
time, the expected next communication point, why a failed instance failed, the parameter values and the
core's declared state (:mod:`fmus.common.state`: its ports and ``STATE``, nested laws, filters and
random generators included). It is kept, serialized or not, as the bytes of one explicit format, so
that a state from memory and one from ``fmi2DeSerializeFMUstate`` go through the same checks:

* header: :data:`MAGIC`, the format version (u16), the model identifier and the core class name
  (u16 length + UTF-8 each), the number of fields (u32);
* per field: its name (u16 length + UTF-8), a type tag (u8) and the value: float64 and int64 (8 bytes),
  bool (1 byte, 0 or 1), UTF-8 string (u32 length + bytes), none (no bytes), float64 or int64 array
  (u8 number of dimensions, 1 or 2, a u32 per dimension, then the items in row-major order);
* at the end the SHA-256 digest of everything before it. It detects damage (a flipped bit, a cut or a
  spliced blob) before anything is parsed; it is not a signature: a host can write any well-formed
  state, which is why every value is also checked. SHA-256 rather than CRC32: it is in the standard
  library as well, costs microseconds on these few kilobytes, and leaves no practical chance for
  damage to go unnoticed, where CRC32's 32 bits would let one damaged blob in 4·10⁹ through.

All integers are little-endian. Reading never calls anything a blob names: the field names are only
compared with the paths that a core built from the blob's parameters declares, every size is checked
against the limits below and against the bytes left before anything is allocated, and
:func:`restore` builds a complete new core (or refuses, with the reason) without touching the
instance it is meant for.
"""
from __future__ import annotations

import hashlib
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from fmus.common.contract import Block, ParameterError
from fmus.common.state import Array, StateError
from fmus.fmi.phases import INITIALIZED, Phase, from_label

__all__ = ["FORMAT_VERSION", "MAGIC", "Restored", "StateRefused", "capture", "decode", "encode", "restore"]

MAGIC = b"SARCFMUS"
#: version 1 was a pickle (refused: it could name any callable of the package)
FORMAT_VERSION = 2
_LEGACY_MAGIC = b"SARC-FMU-STATE/1\n"
_DIGEST = 32
#: limits of a blob, checked before the bytes they announce are read
MAX_BYTES = 16 << 20
MAX_FIELDS = 4096
MAX_NAME = 256
MAX_TEXT = 1 << 20
MAX_ITEMS = 1 << 16

_F64, _I64, _BOOL, _STR, _NONE, _F64_ARRAY, _I64_ARRAY = range(1, 8)
_TAG_NAMES = {_F64: "float64", _I64: "int64", _BOOL: "bool", _STR: "string", _NONE: "none",
              _F64_ARRAY: "float64 array", _I64_ARRAY: "int64 array"}
#: the fields of the instance itself; the parameters are ``param.<name>``, the core's ``core.<path>``
_PHASE, _INITIALIZED, _T0, _T_NEXT = "fmu.phase", "fmu.initialized", "fmu.t0", "fmu.t_next"
_FAILURE = "fmu.failure"
#: the FMU's own clock: the next point is t_base + n h (h NaN before the first step, see the slave)
_T_BASE, _H, _N = "fmu.clock.t_base", "fmu.clock.h", "fmu.clock.n"
_PARAM, _CORE = "param.", "core."
#: the value type of a parameter of each kind (fmus.common.contract.Param.kind)
_PARAM_TYPES = {"real": float, "integer": int, "boolean": bool, "string": str}
_TYPE_NAMES = {float: "a float64", int: "an int64", bool: "a boolean", str: "a string"}


class StateRefused(ValueError):
    """A state that cannot be set: the message says which part and why."""


# -- bytes -------------------------------------------------------------------------------------------

def _text(s: str, size: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack(size, len(b)) + b


def _value(v: Any) -> bytes:
    if v is None:
        return bytes([_NONE])
    if type(v) is bool:
        return bytes([_BOOL, v])
    if type(v) is int:
        return bytes([_I64]) + struct.pack("<q", v)
    if type(v) is float:
        return bytes([_F64]) + struct.pack("<d", v)
    if type(v) is str:
        return bytes([_STR]) + _text(v, "<I")
    if isinstance(v, Array):
        head = bytes([_I64_ARRAY if v.integer else _F64_ARRAY, len(v.shape)]) + struct.pack(
            f"<{len(v.shape)}I", *v.shape)
        return head + struct.pack(f"<{len(v.items)}{'q' if v.integer else 'd'}", *v.items)
    raise TypeError(f"a state value of type {type(v).__name__} has no encoding")


def encode(model: str, core: str, fields: Mapping[str, Any]) -> bytes:
    """The bytes of a state of FMU ``model`` (core class ``core``) with ``fields`` (plain values)."""
    parts = [MAGIC, struct.pack("<H", FORMAT_VERSION), _text(model, "<H"), _text(core, "<H"),
             struct.pack("<I", len(fields))]
    for name, v in fields.items():
        parts.append(_text(name, "<H"))
        parts.append(_value(v))
    body = b"".join(parts)
    return body + hashlib.sha256(body).digest()


class _Reader:
    def __init__(self, data: bytes, end: int):
        self.data, self.pos, self.end = data, 0, end

    def take(self, n: int, what: str) -> bytes:
        if n > self.end - self.pos:
            raise StateRefused(f"{what} needs {n} bytes, {self.end - self.pos} are left (truncated or a "
                               "wrong size)")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str, what: str):
        return struct.unpack(fmt, self.take(struct.calcsize(fmt), what))

    def text(self, size: str, limit: int, what: str) -> str:
        (n,) = self.unpack(size, what)
        if n > limit:
            raise StateRefused(f"{what} declares {n} bytes, more than the limit of {limit}")
        try:
            return self.take(n, what).decode("utf-8")
        except UnicodeDecodeError as err:
            raise StateRefused(f"{what} is not UTF-8 ({err.reason})") from None


def _read_value(r: _Reader, name: str) -> Any:
    (tag,) = r.unpack("<B", f"the type of field '{name}'")
    if tag == _F64:
        return r.unpack("<d", f"field '{name}'")[0]
    if tag == _I64:
        return r.unpack("<q", f"field '{name}'")[0]
    if tag == _BOOL:
        (b,) = r.unpack("<B", f"field '{name}'")
        if b > 1:
            raise StateRefused(f"field '{name}': boolean byte {b}: allowed 0 or 1")
        return b == 1
    if tag == _STR:
        return r.text("<I", MAX_TEXT, f"field '{name}'")
    if tag == _NONE:
        return None
    if tag in (_F64_ARRAY, _I64_ARRAY):
        (ndim,) = r.unpack("<B", f"the dimensions of field '{name}'")
        if ndim not in (1, 2):
            raise StateRefused(f"field '{name}': {ndim} dimensions: allowed 1 or 2")
        shape = r.unpack(f"<{ndim}I", f"the shape of field '{name}'")
        n = math.prod(shape)
        if n > MAX_ITEMS:
            raise StateRefused(f"field '{name}': shape {shape} has {n} items, more than the limit of "
                               f"{MAX_ITEMS}")
        raw = r.take(8 * n, f"the {n} items of field '{name}'")
        return Array(tuple(shape), struct.unpack(f"<{n}{'q' if tag == _I64_ARRAY else 'd'}", raw),
                     integer=tag == _I64_ARRAY)
    raise StateRefused(f"field '{name}': unknown type tag {tag} (allowed: "
                       + ", ".join(f"{t} {n}" for t, n in _TAG_NAMES.items()) + ")")


def decode(data: bytes, model: str, core: str) -> dict[str, Any]:
    """The fields of a state of FMU ``model`` (core class ``core``); :class:`StateRefused` otherwise."""
    if not isinstance(data, (bytes, bytearray)):
        raise StateRefused(f"not a state of this FMU (a {type(data).__name__})")
    data = bytes(data)
    size = len(data)
    if data.startswith(_LEGACY_MAGIC):
        raise StateRefused(f"the {size} bytes are a state of format 1 (a pickle), which this FMU no longer "
                           f"reads: save the state again with this FMU")
    if not data.startswith(MAGIC):
        raise StateRefused(f"the {size} bytes are not a serialized state of FMU '{model}' (bad header)")
    if size > MAX_BYTES:
        raise StateRefused(f"the serialized state has {size} bytes, more than the limit of {MAX_BYTES}")
    end = size - _DIGEST
    if end < len(MAGIC) or hashlib.sha256(data[:end]).digest() != data[end:]:
        raise StateRefused(f"the {size} bytes of the serialized state are damaged (SHA-256 checksum "
                           "mismatch: truncated, or altered)")
    r = _Reader(data, end)
    r.take(len(MAGIC), "the header")
    (version,) = r.unpack("<H", "the format version")
    if version != FORMAT_VERSION:
        raise StateRefused(f"a state of format version {version}; this FMU reads version {FORMAT_VERSION}")
    found_model = r.text("<H", MAX_NAME, "the model identifier")
    found_core = r.text("<H", MAX_NAME, "the core class name")
    if (found_model, found_core) != (model, core):
        raise StateRefused(f"the serialized state is one of FMU {found_model!r} (core {found_core}), not "
                           f"{model!r} (core {core})")
    (count,) = r.unpack("<I", "the field count")
    if count > MAX_FIELDS:
        raise StateRefused(f"the state declares {count} fields, more than the limit of {MAX_FIELDS}")
    fields: dict[str, Any] = {}
    for _ in range(count):
        name = r.text("<H", MAX_NAME, "a field name")
        if name in fields:
            raise StateRefused(f"field '{name}' appears twice")
        fields[name] = _read_value(r, name)
    if r.pos != end:
        raise StateRefused(f"{end - r.pos} bytes follow the {count} declared fields")
    return fields


# -- the state of an instance ------------------------------------------------------------------------

def capture(model: str, core_cls: type[Block], phase: Phase, initialized: bool, t0: float,
            clock: tuple[float, float, int], t_next: float, failure: str, params: Mapping[str, Any],
            core: Block) -> bytes:
    """The state of an instance of FMU ``model`` (``initialized``: its core was; ``clock``: the slave's
    ``(t_base, h, n)``), as bytes."""
    t_base, h, n = clock
    fields: dict[str, Any] = {_PHASE: phase.label, _INITIALIZED: initialized, _T0: float(t0),
                              _T_BASE: float(t_base), _H: float(h), _N: int(n), _T_NEXT: float(t_next),
                              _FAILURE: failure}
    for p in core_cls.PARAMS:
        fields[_PARAM + p.name] = _PARAM_TYPES[p.kind](params[p.name])
    fields.update((_CORE + k, v) for k, v in core.get_state(initialized).items())
    return encode(model, core_cls.__name__, fields)


@dataclass
class Restored:
    """A state decoded and checked completely, with its new core: ready to be put in place as a whole."""

    phase: Phase
    initialized: bool
    t0: float
    clock: tuple[float, float, int]
    t_next: float
    failure: str
    params: dict[str, Any]
    core: Block


def _field(fields: dict, name: str, kind: type) -> Any:
    if name not in fields:
        raise StateRefused(f"field '{name}' is missing")
    v = fields.pop(name)
    if type(v) is not kind:
        shown = f"{v!r}"[:80] if not isinstance(v, Array) else f"an array of shape {v.shape}"
        raise StateRefused(f"field '{name}' = {shown} ({type(v).__name__}): allowed {_TYPE_NAMES[kind]}")
    return v


def restore(data: Any, model: str, core_cls: type[Block]) -> Restored:
    """Decode ``data`` and check all of it; :class:`StateRefused` naming the first problem otherwise."""
    fields = decode(data, model, core_cls.__name__)
    label = _field(fields, _PHASE, str)
    try:
        phase = from_label(label)
    except KeyError:
        raise StateRefused(f"field '{_PHASE}' = {label[:80]!r}: allowed one of "
                           + ", ".join(repr(p.label) for p in Phase)) from None
    # fmi2Terminate is allowed before initialization: a terminated core may never have been initialized
    initialized = _field(fields, _INITIALIZED, bool)
    if initialized != (phase in INITIALIZED) and phase is not Phase.TERMINATED:
        raise StateRefused(f"field '{_INITIALIZED}' = {initialized} contradicts phase '{label}'")
    t0, t_next = _field(fields, _T0, float), _field(fields, _T_NEXT, float)
    t_base, h, n = _field(fields, _T_BASE, float), _field(fields, _H, float), _field(fields, _N, int)
    for name, t in ((_T0, t0), (_T_BASE, t_base), (_T_NEXT, t_next)):
        if not math.isfinite(t):
            raise StateRefused(f"field '{name}' = {t!r} s: allowed a finite number")
    # the clock must name the point it says comes next: the slave's steps rely on it
    if math.isnan(h):
        if n != 0 or t_next != t_base:
            raise StateRefused(f"fields '{_N}' = {n}, '{_T_NEXT}' = {t_next!r} s: before a step size is known "
                               f"(h = nan) allowed n = 0 and t_next = t_base = {t_base!r} s")
    elif not 0.0 < h < math.inf:
        raise StateRefused(f"field '{_H}' = {h!r} s: allowed a finite step > 0 (or nan before the first step)")
    elif not 0 <= n <= 2**53 or t_next != t_base + n * h:
        raise StateRefused(f"fields '{_N}' = {n}, '{_T_NEXT}' = {t_next!r} s: allowed 0 <= n <= 2^53 and "
                           f"t_next = t_base + n h = {t_base + n * h if 0 <= n <= 2**53 else math.nan!r} s")
    failure = _field(fields, _FAILURE, str)
    params = {p.name: _field(fields, _PARAM + p.name, _PARAM_TYPES[p.kind]) for p in core_cls.PARAMS}
    stray = sorted(k for k in fields if not k.startswith(_CORE))
    if stray:
        raise StateRefused(f"field '{stray[0]}' is not part of a state of FMU '{model}'")
    try:
        # parameters are checked at fmi2ExitInitializationMode: before it, any value the host set is a state
        core = core_cls(**params) if initialized else core_cls()
        if initialized:
            core.initialize(t0)
        # an instance that failed or terminated takes no further step: its values may be what it failed on
        core.set_state({k[len(_CORE):]: v for k, v in fields.items()}, initialized,
                       finite=phase is Phase.STEPPING)
    except ParameterError as err:
        raise StateRefused(str(err)) from None
    except StateError as err:
        raise StateRefused(f"core {core_cls.__name__}, {err}") from None
    except MemoryError as err:
        raise StateRefused(f"the core {core_cls.__name__} cannot take this state: the process ran out of memory "
                           f"building it from the state's parameters and fields (MemoryError{': ' if str(err) else ''}"
                           f"{err})") from None
    except Exception as err:  # noqa: BLE001 - any failure to build the core is a refusal with its reason
        raise StateRefused(f"the core {core_cls.__name__} cannot take this state: {type(err).__name__}: "
                           f"{err}") from None
    return Restored(phase, initialized, t0, (t_base, h, n), t_next, failure, params, core)

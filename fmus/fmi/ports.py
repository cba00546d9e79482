"""The Real ports of an FMU instance in memory that the native launcher reads and writes without Python.

A master sets an FMU's inputs, steps it and gets its outputs every communication step. The slave keeps
its port values, as of the end of its last call, in a :class:`PortBlock`: a ``bytearray`` whose bytes the
launcher (``fmubuild/native/ports.c``) holds as well. ``fmi2GetReal`` of ports then copies from it, and
``fmi2SetReal`` of inputs copies into it, in C; only ``fmi2DoStep`` and the calls that need the model
enter the interpreter. Three flags tell the launcher when it must call the slave instead:

* ``settable`` (written by the slave): the slave's phase allows ``fmi2SetReal`` of inputs; otherwise the
  slave refuses the call with its message, so the launcher passes it on.
* ``pending`` (set by the launcher): inputs were set in the block that the core has not taken yet; the
  slave clears it and takes them (:meth:`PortBlock.take_inputs`) at the start of its next call, whichever.
* ``stale`` (set by the launcher with ``pending``, and by the slave): the outputs in the block may not be
  those of the current inputs and parameters (an input or parameter was set since they were computed);
  a ``fmi2GetReal`` goes to the slave, which computes them as its ``get_real`` does.

The launcher takes a request in C only if every value reference in it is a port of the block (an input,
to set), and a set only if every value and their sum are finite; anything else goes to the slave, which
refuses or handles it as it always has. The C side takes no interpreter lock: an instance's block is
touched only by calls on that instance, which FMI never makes concurrently. Layout, in the machine's
byte order (``ports.h`` declares the same; ``tests/launcher/test_ports.py`` checks that they agree)::

    offset 0   uint32  MAGIC
           4   uint32  number of inputs n_in
           8   uint32  number of outputs n_out
           12  uint32  0
           16  uint32  value reference of each output, then of each input
           F   uint8   settable, pending, stale, then five 0 (F: the first multiple of 8 after the references)
           F+8 float64 value of each output, then of each input

The flags sit just before the outputs, so that the end of a step writes both in one ``pack_into``.
"""
from __future__ import annotations

import functools
import struct
from collections.abc import Sequence

__all__ = ["MAGIC", "PortBlock", "flags_offset"]

#: the first word of a port block ("SARP" read as a little-endian uint32)
MAGIC = 0x50524153
_HEADER = struct.Struct("=IIII")
_FLAGS = struct.Struct("=BBB5x")
#: the flag bytes, from the flags' offset
SETTABLE, PENDING, STALE = 0, 1, 2


def flags_offset(n_ports: int) -> int:
    """Where the flags of a block with ``n_ports`` ports are: after the references, 8-byte aligned."""
    end = _HEADER.size + 4 * n_ports
    return (end + 7) // 8 * 8


class PortBlock:
    """The port values of one slave, shared with the launcher (see the module docstring)."""

    __slots__ = ("block", "view", "pending", "write_step", "_inputs", "_flags", "_all")

    def __init__(self, input_refs: Sequence[int], output_refs: Sequence[int]):
        refs = tuple(output_refs) + tuple(input_refs)
        if len(set(refs)) != len(refs):
            raise ValueError(f"a port block takes each value reference once, got {refs}")
        n_out, n = len(output_refs), len(refs)
        self._flags = flags_offset(n)
        #: the memory the launcher holds; never resized (the view below pins its size)
        self.block = bytearray(self._flags + 8 + 8 * n)
        #: the block's bytes; ``view[pending]`` is true when the launcher set inputs (see take_inputs)
        self.view = memoryview(self.block)
        self.pending = self._flags + PENDING
        _HEADER.pack_into(self.view, 0, MAGIC, n - n_out, n_out, 0)
        struct.pack_into(f"={n}I", self.view, _HEADER.size, *refs)
        #: ``_inputs()``: the inputs in the block, as a tuple, in one C call
        self._inputs = functools.partial(struct.Struct(f"={n - n_out}d").unpack_from, self.view,
                                        self._flags + 8 + 8 * n_out)
        self._all = struct.Struct(f"=BBB5x{n}d")
        #: ``write_step(settable, False, stale, *outputs)``: the flags and outputs after a call that changes no
        #: input (a step), in one C call
        self.write_step = functools.partial(struct.Struct(f"=BBB5x{n_out}d").pack_into, self.view, self._flags)

    def take_inputs(self) -> tuple[float, ...] | None:
        """The inputs the launcher set since the last call, or None when it set none."""
        return self.take() if self.view[self.pending] else None

    def take(self) -> tuple[float, ...]:
        """The inputs in the block, the pending flag cleared: :meth:`take_inputs` for a caller that has seen
        the flag set (the slave's entry points read it inline, the one check of the hot path)."""
        self.view[self.pending] = 0
        return self._inputs()

    def publish(self, outputs: Sequence[float], inputs: Sequence[float], stale: bool, settable: bool) -> None:
        """The slave's outputs and inputs as they are now, and whether the outputs are stale and the inputs
        settable. The launcher's pending inputs have been taken (there are none)."""
        self._all.pack_into(self.view, self._flags, settable, False, stale, *outputs, *inputs)

    def values(self) -> tuple[float, ...]:
        """Every value in the block, outputs then inputs."""
        return self._all.unpack_from(self.view, self._flags)[3:]

    def flags(self) -> tuple[bool, bool, bool]:
        """(settable, pending, stale)."""
        return tuple(map(bool, _FLAGS.unpack_from(self.view, self._flags)))

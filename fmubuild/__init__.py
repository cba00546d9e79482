"""Building the FMUs (host side, never shipped): :mod:`.build` (pythonfmu and the Cython kernels) and
:mod:`.launcher` (the C launcher for non-Python hosts, from ``native/``)."""

"""Everything that ends up inside an FMU: pure cores (no FMI imports) plus thin pythonfmu adapters.

This package is bundled, byte-identical, into every FMU built by :mod:`fmus.build`; all Python FMUs
loaded in one process share one interpreter and module cache, so the copies must never differ.
"""
__version__ = "0.1.0"

"""``orchestrate report CHAPTER``: run a chapter's scenarios and write ``report.md`` and ``report.json``.

Each report puts the thesis's numbers beside ours (with their ratio) and checks every qualitative claim
of the spec's §6.1 for that chapter with a measured yes/no. The runner is :mod:`orchestrate.reports.runner`;
each chapter is one module here (``ch2`` … ``ch5``) declaring its runs, tables, figures and claims.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from orchestrate.scenario import ScenarioError

if TYPE_CHECKING:
    from orchestrate.reports.runner import Chapter
    from orchestrate.scenario import RunOptions, Scenario

__all__ = ["CHAPTERS", "generate", "load"]

#: the chapters' names, each the module ``orchestrate.reports.<name>`` with its ``CHAPTER``; imported on
#: demand, so that the CLI offers the names without loading the master and matplotlib
CHAPTERS: tuple[str, ...] = ("ch2", "ch3", "ch4", "ch5")


def load(name: str) -> Chapter:
    """The chapter ``name`` (one of :data:`CHAPTERS`)."""
    if name not in CHAPTERS:
        raise ScenarioError(f"unknown report {name!r}; known: {', '.join(CHAPTERS)}")
    return importlib.import_module(f"{__name__}.{name}").CHAPTER


def generate(name: str, out: Path, opts: RunOptions | None = None,
             edit: Callable[[Scenario], Scenario] | None = None) -> Path:
    """Run the chapter ``name`` (each scenario first edited by ``edit``, e.g. the command line's --set) into
    ``out`` and write its report there; the path of ``report.md``."""
    from orchestrate.reports import runner

    return runner.generate(load(name), out, opts, edit)

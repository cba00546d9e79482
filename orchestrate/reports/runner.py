"""The report runner: run a chapter's runs, then write ``report.md`` (with figures) and ``report.json``.

A chapter is data: its runs (:class:`RunSpec`), the thesis's numbers, its extra tables, figures and
claims (:class:`Claim`). Everything in a report comes from the runs just made; nothing is typed in by
hand except the thesis's own numbers (spec §6.2–§6.3).
"""
from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from orchestrate.outputs import write_text
from orchestrate import progress, scenario
from orchestrate.api import SimulationError, simulate
from orchestrate.api import SimulationResult as Outcome
from orchestrate.scenario import RunOptions, Scenario

__all__ = ["INDICES", "Chapter", "Claim", "Outcomes", "RunSpec", "check_claims", "fmt", "generate",
           "index_table", "run_all", "tracking_error", "write"]

log = logging.getLogger("orchestrate")

#: the thesis's performance indices (metrics key, column header), in the order of its tables
INDICES: tuple[tuple[str, str], ...] = (
    ("eM_um", "e_M [µm]"), ("eF_um", "e_F [µm]"), ("L2e_um", "L2[e] [µm]"), ("L2u_V", "L2[u] [V]"),
    ("Cu", "C_u [-]"))

Outcomes = Mapping[str, Outcome]


@dataclass(frozen=True)
class RunSpec:
    """One run of a chapter: a bundled scenario, how the report labels it, and its parameter overrides.

    Several runs of one scenario differ by ``variant``, which makes their keys (and output folders)
    distinct: ``ch3-p2p-mass-a+auto``.
    """

    scenario: str
    controller: str
    condition: str
    #: {component: {parameter: value}}, applied on top of the user's edits (these win)
    parameters: Mapping[str, Mapping[str, object]] = field(default_factory=dict)
    variant: str = ""
    #: the thesis's values of :data:`INDICES` for this run, when it reports them
    thesis: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.thesis is not None and len(self.thesis) != len(INDICES):
            raise ValueError(f"RunSpec {self.key!r}: thesis has {len(self.thesis)} values; it needs one per index "
                             f"({', '.join(k for k, _ in INDICES)})")

    @property
    def key(self) -> str:
        return f"{self.scenario}+{self.variant}" if self.variant else self.scenario

    def scenario_for(self, edit: Callable[[Scenario], Scenario] | None = None) -> Scenario:
        """The bundled scenario with the user's edits (``edit``, e.g. the command line's ``--set``), then this
        run's parameters over them."""
        scen = scenario.load(self.scenario)
        return (edit(scen) if edit is not None else scen).with_parameters(self.parameters)

    def options(self, opts: RunOptions, out: Path) -> RunOptions:
        """The user's run options with this run's output folder ``out/<key>``."""
        return replace(opts, out=Path(out) / self.key)


@dataclass(frozen=True)
class Claim:
    """A qualitative claim of the thesis and its check: the outcomes -> (holds, what was measured)."""

    text: str
    check: Callable[[Outcomes], tuple[bool, str]]


@dataclass(frozen=True)
class Chapter:
    """A chapter's report: its runs (in the order of its tables), claims, notes, tables and figures."""

    name: str
    title: str
    runs: tuple[RunSpec, ...]
    claims: tuple[Claim, ...] = ()
    notes: str = ""
    #: draws the chapter's own figures into the output folder -> [(caption, file name)]
    figures: Callable[[Outcomes, Path], list[tuple[str, str]]] | None = None
    #: extra markdown lines (tables) made from the runs
    tables: Callable[[Outcomes], list[str]] | None = None
    #: further metrics keys stored in report.json beside :data:`INDICES`
    extra_indices: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        keys = [spec.key for spec in self.runs]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:  # each run has its own output folder and report.json entry
            raise ValueError(f"chapter {self.name!r}: run keys must be distinct; repeated: {', '.join(twice)} "
                             "(give repeated scenarios a variant)")


def tracking_error(o: Outcome) -> np.ndarray:
    """Position minus reference, with the signals the scenario's indices use."""
    s = o.scenario.metrics
    return o[s["position"]] - o[s["reference"]]


def fmt(x: float | None) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return f"{x:.4g}" if abs(x) < 1e4 else f"{x:.3e}"


def run_all(chapter: Chapter, out: Path, opts: RunOptions | None = None,
            edit: Callable[[Scenario], Scenario] | None = None) -> dict[str, Outcome]:
    """Run every run of the chapter (:meth:`RunSpec.scenario_for`, :meth:`RunSpec.options`); {run key:
    result}. A run that fails is kept with what it recorded, and the report says it failed."""
    opts = opts or RunOptions()
    outs: dict[str, Outcome] = {}
    with progress.task(len(chapter.runs), f"report {chapter.name}", "runs") as bar:
        for spec in chapter.runs:
            bar.update(0, note=spec.key)
            run_opts = spec.options(opts, out)
            # the claims and figures read whole signals: keep the record in memory (a long run given an
            # output folder would stream it to disk), then save it into the run's folder
            try:
                res = simulate(spec.scenario_for(edit), replace(run_opts, out=None))
            except SimulationError as err:
                res = err.result
            res.save(run_opts.out)
            outs[spec.key] = res
            bar.update(1)
    return outs


def _finite_or_none(x: object) -> object:
    # strict JSON has no NaN: an index that could not be computed is null, as "–" in report.md
    return None if isinstance(x, float) and not np.isfinite(x) else x


def index_table(chapter: Chapter, outs: Outcomes) -> dict[str, dict[str, object]]:
    """{run key: {index: value or None}} for every run: every index of :data:`INDICES`, then the extra ones."""
    keys = [k for k, _ in INDICES] + list(chapter.extra_indices)
    return {spec.key: {k: _finite_or_none(outs[spec.key].metrics.get(k)) for k in keys} for spec in chapter.runs}


def check_claims(chapter: Chapter, outs: Outcomes) -> list[dict[str, object]]:
    verdicts = []
    for c in chapter.claims:
        try:
            ok, detail = c.check(outs)
        except (KeyError, ValueError, IndexError) as e:  # a failed or short run lacks a signal or metric
            ok, detail = False, f"could not be evaluated: {e}"
        verdicts.append({"claim": c.text, "holds": bool(ok), "measured": detail})
    return verdicts


def _index_cells(metrics: Mapping[str, object], thesis: tuple[float, ...] | None) -> list[str]:
    cells = []
    for i, (key, _) in enumerate(INDICES):
        ours = metrics.get(key)
        if thesis is not None and ours is not None:
            cells.append(f"{fmt(ours)} / {fmt(thesis[i])} / {ours / thesis[i]:.2f}")
        else:
            cells.append(fmt(ours))
    return cells


def _markdown(chapter: Chapter, outs: Outcomes, out: Path, backend: str, verdicts: list[dict[str, object]],
              figures: list[tuple[str, str]]) -> list[str]:
    lines = [f"# {chapter.title}", "",
             f"Generated by `orchestrate report {chapter.name}`; every number below was measured in this run "
             f"(backend `{backend}`). Figures and raw results are in the sub-folders.", ""]
    if chapter.notes:
        lines += [chapter.notes, ""]
    lines += ["## Runs", "", "| scenario | controller | condition | thesis ref. | steps | wall [s] |",
              "|---|---|---|---|---|---|"]
    for spec in chapter.runs:
        o = outs[spec.key]
        status = "" if o.ok else f" **FAILED: {o.failure['message']}**"
        lines.append(f"| `{spec.key}` | {spec.controller} | {spec.condition} | {o.scenario.thesis} | "
                     f"{o.steps} | {o.metrics.get('wall_s', 0):.1f}{status} |")
    lines += ["", "## Indices (ours, thesis, ratio ours/thesis)", "",
              "| controller | condition | " + " | ".join(h for _, h in INDICES) + " |",
              "|---|---|" + "---|" * len(INDICES)]
    for spec in chapter.runs:
        cells = _index_cells(outs[spec.key].metrics, spec.thesis)
        lines.append(f"| {spec.controller} | {spec.condition} | " + " | ".join(cells) + " |")
    if chapter.tables:
        lines += [""] + chapter.tables(outs)
    lines += ["", "## Claims of the thesis (spec §6.1), checked", "", "| claim | measured | holds |",
              "|---|---|---|"]
    for v in verdicts:
        cell = str(v["measured"]).replace("|", "\\|")  # |e| would split a markdown table cell
        lines.append(f"| {v['claim']} | {cell} | {'yes' if v['holds'] else 'no'} |")
    lines += ["", "## Figures", ""]
    for spec in chapter.runs:
        if (out / spec.key / "tracking.png").exists():
            lines.append(f"**{spec.key}** ({spec.controller}, {spec.condition})\n\n"
                         f"![{spec.key}]({spec.key}/tracking.png)\n")
    for caption, fname in figures:
        lines.append(f"**{caption}**\n\n![{caption}]({fname})\n")
    return lines


def write(chapter: Chapter, outs: Outcomes, out: Path, backend: str) -> Path:
    """Draw the chapter's figures, write ``report.md`` and ``report.json`` into ``out``; the path of report.md."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    verdicts = check_claims(chapter, outs)
    figures = chapter.figures(outs, out) if chapter.figures else []
    write_text(out / "report.md", "\n".join(_markdown(chapter, outs, out, backend, verdicts, figures)) + "\n")
    report = {"indices": index_table(chapter, outs), "claims": verdicts}
    write_text(out / "report.json", json.dumps(report, indent=2, allow_nan=False) + "\n")
    return out / "report.md"


def generate(chapter: Chapter, out: Path, opts: RunOptions | None = None,
             edit: Callable[[Scenario], Scenario] | None = None) -> Path:
    opts = opts or RunOptions()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return write(chapter, run_all(chapter, out, opts, edit), out, opts.backend)

"""The figures the commands write: a run's ``tracking.png`` (position, tracking error, a zoom on the move
with the largest error, control input), any recorded signals (``orchestrate plot``,
:meth:`SimulationResult.plot`), a sweep's ``summary.png`` and a tuning's ``pareto.png``.

One table, :data:`LABELS`, names the indices and the signals figures show most; every other
``component.variable`` takes its unit and description from the cores' contract (:mod:`fmus.registry`:
each port and parameter declares them), so every axis carries a unit. Lengths are drawn in µm, mm or m,
whichever keeps the numbers short. Titles say what was run: the scenario, its edits against the bundled
scenario (``--set``, ``--rate``, ``--replace``, …), the scheme, backend and rate, and the failure, with
the failure time marked on every time axis.

Figures use matplotlib's object API (no pyplot global state), so that long-lived processes (sweeps,
reports) do not accumulate figures.
"""
from __future__ import annotations

import difflib
import fnmatch
import functools
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from orchestrate.cosim import ConfigurationError

__all__ = ["LABELS", "Quantity", "TrackingData", "axis_label", "failure_marker", "failure_summary", "figure",
           "length_scale", "match_signals", "pareto_plot", "plot_run_folder", "quantity", "read_run_folder",
           "run_title", "signals_plot", "summary_plot", "tracking", "unit_text", "wrap", "zoom_window",
           "error_band"]

#: characters per title line at the figures' title font size (9 pt on an 8 in wide figure)
TITLE_WIDTH = 100


@dataclass(frozen=True)
class Quantity:
    """What an axis or a legend entry says about a key: its name and its unit (``""`` when it has none)."""

    name: str
    unit: str = ""


#: the indices (spec §7, as in ``metrics.json`` and a sweep's ``results.csv``), the run statistics and the
#: signals figures show most, by key (a signal by its variable name, whatever its component is called)
LABELS: dict[str, Quantity] = {
    "eM_um": Quantity("e_M = max |e|", "µm"),
    "eF_um": Quantity("e_F = max |e| over the last 2 s", "µm"),
    "L2e_um": Quantity("L2[e] = RMS of e", "µm"),
    "L2u_V": Quantity("L2[u] = RMS of u", "V"),
    "Cu": Quantity("C_u = L2[Δu] / L2[u]", "–"),
    "umax_V": Quantity("max |u_demand|", "V"),
    "m_star_kg": Quantity("batch mass estimate m*", "kg"),
    "t_m_star_s": Quantity("time m* becomes valid", "s"),
    "eM_before_um": Quantity("max |e| before the gain switch", "µm"),
    "eM_after_um": Quantity("max |e| after the gain switch", "µm"),
    "ts5um_s": Quantity("5 µm settling time", "s"),
    "steps": Quantity("steps"),
    "wall_s": Quantity("wall time", "s"),
    "us_per_step": Quantity("wall time per step", "µs"),
    "x": Quantity("true position x", "m"),
    "x_meas": Quantity("measured position x_meas", "m"),
    "x_d": Quantity("reference x_d", "m"),
    "u": Quantity("control input u", "V"),
    "m_star_running": Quantity("running batch mass estimate", "kg"),
}

#: what an axis of signals of one unit shows, by the unit
_DIMENSIONS = {"m": "length", "m/s": "velocity", "m/s2": "acceleration", "V": "voltage", "N": "force",
               "kg": "mass", "s": "time", "N.s/m": "viscous coefficient", "1/s": "rate"}
#: how the figures write the units the cores declare (:data:`fmus.fmi.variables.UNITS` spellings)
_UNIT_TEXT = {"m/s2": "m/s²", "m/(s2.V)": "m/(s²·V)", "N.s/m": "N·s/m", "1/s2": "1/s²", "1/s3": "1/s³",
              "N/V": "N/V"}
#: a length axis in the first of these whose range keeps its numbers below 1000
_LENGTHS = (("µm", 1e-6), ("mm", 1e-3), ("m", 1.0))


@functools.cache
def _contract() -> dict[str, tuple[str, str]]:
    """``model.variable`` and ``variable`` -> (unit, description) of every port and parameter of the cores
    (a variable name means one unit in all of them; its description is of the first core declaring it)."""
    from fmus.registry import FMUS

    out: dict[str, tuple[str, str]] = {}
    for model, entry in FMUS.items():
        core = entry.core_class()
        for spec in (*core.OUTPUTS, *core.INPUTS, *core.PARAMS):
            out[f"{model.lower()}.{spec.name}"] = (spec.unit, spec.description)
            out.setdefault(spec.name, (spec.unit, spec.description))
    return out


def _short(description: str) -> str:
    """A description up to its first parenthesis or semicolon: short enough for an axis."""
    for mark in (" (", ";", ", used"):
        description = description.split(mark)[0]
    return description.strip()


def unit_text(unit: str) -> str:
    return _UNIT_TEXT.get(unit, unit)


def quantity(key: str) -> Quantity:
    """The name and unit of a metric (``eM_um``), a signal or parameter (``plant.x``, ``plant.m``,
    ``controller.sdcarc.k1``) or a sweep key (``signal.plant.u_dist.values.1``): from :data:`LABELS`,
    else from the cores' contract; a key neither knows is its own name, without a unit."""
    if key in LABELS:
        return LABELS[key]
    contract = _contract()
    if key.startswith("signal."):
        parts = key.split(".")
        if len(parts) == 5 and parts[3] in ("times", "values"):
            target = f"{parts[1]}.{parts[2]}"
            if parts[3] == "times":
                return Quantity(f"{target}: time of step {parts[4]}", "s")
            unit = contract.get(f"{parts[1]}.{parts[2]}", contract.get(parts[2], ("", "")))[0]
            return Quantity(f"{target}: value {parts[4]}", unit)
        return Quantity(key)
    comp, dot, var = key.partition(".")
    if not dot:
        return Quantity(key)
    unit, description = contract.get(f"{comp}.{var}", contract.get(var, ("", "")))
    if var in LABELS:
        return Quantity(f"{LABELS[var].name} ({comp})", LABELS[var].unit)
    return Quantity(f"{key}, {_short(description)}" if description else key, unit)


def axis_label(key: str | Quantity, unit: str | None = None) -> str:
    """``name [unit]``: the key's :func:`quantity`, with ``unit`` in place of its own when given (a scaled
    length)."""
    q = key if isinstance(key, Quantity) else quantity(key)
    u = unit_text(q.unit if unit is None else unit)
    return f"{q.name} [{u}]" if u else q.name


def length_scale(values: np.ndarray | Sequence[float]) -> tuple[float, str]:
    """(factor, unit) drawing lengths in metres as µm, mm or m: the first that keeps the largest finite
    magnitude below 1000 (a diverged run's −0.12 m is −120 mm, not −120000 µm)."""
    v = np.asarray(values, dtype=float)
    v = np.abs(v[np.isfinite(v)])
    peak = float(v.max()) if v.size else 0.0
    for unit, f in _LENGTHS[:-1]:
        if peak < 1000.0 * f:
            return 1.0 / f, unit
    return 1.0, "m"


def wrap(lines: Iterable[str], width: int = TITLE_WIDTH) -> str:
    """Title lines, each wrapped to ``width`` characters (a long description stays whole, on more lines)."""
    out: list[str] = []
    for line in lines:
        out += textwrap.wrap(line, width, break_on_hyphens=False) or [""]
    return "\n".join(out)


def figure(rows: int, cols: int = 1, size=(8, 5.5), sharex=True):
    fig = Figure(figsize=size, constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


# -- what was run: the title ----------------------------------------------------------------------------

def _value(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _signal_text(sig) -> str:
    unit = unit_text(quantity(sig.target).unit)
    steps = ", ".join(f"{v:g}{' ' + unit if unit else ''} from {t:g} s" for t, v in zip(sig.times, sig.values))
    return f"{sig.target} = {steps}"


def _edits(scen) -> tuple[list[str], bool]:
    """The scenario's edits against the bundled scenario of its name (parameters, signals, rates, wiring),
    as ``--set``-like items, and whether it is a bundled one; of another scenario, all its parameters,
    signals, rates and wiring edits."""
    from orchestrate import scenario as scenario_mod

    base = None
    if scen.name in scenario_mod.names():
        bundled = scenario_mod.load(scen.name)
        if bundled.system_path.resolve() == scen.system_path.resolve():
            base = bundled
    items = []
    base_params = base.parameters if base is not None else {}
    for comp, values in scen.parameters.items():
        for param, v in values.items():
            if base is None or base_params.get(comp, {}).get(param, _MISSING) != v:
                items.append(f"{comp}.{param} = {_value(v)}")
    base_signals = {s.target: s for s in (base.signals if base is not None else ())}
    for sig in scen.signals:
        if base_signals.get(sig.target) != sig:
            items.append(_signal_text(sig))
    base_rates = base.rates if base is not None else {}
    for comp, hz in scen.rates.items():
        if base_rates.get(comp) != hz:
            items.append(f"{comp} at {hz:g} Hz")
    for e in scen.edits:
        items.append({"replace": f"{e.a} replaced by {Path(e.b).name}", "add": f"{e.a} added ({Path(e.b).name})",
                      "connect": f"{e.a} -> {e.b}"}.get(e.kind, f"{e.kind} {e.a} {e.b}"))
    return items, base is not None


_MISSING = object()


def _hz(h: float) -> str:
    return f"{1.0 / h / 1000:g} kHz" if 1.0 / h >= 1000 else f"{1.0 / h:g} Hz"


def run_title(scen, options=None, failure: Mapping[str, Any] | None = None, what: str = "") -> str:
    """The title of a run's figure, wrapped: the scenario's name (and ``what`` the figure shows), the
    failure, the scenario's description, its edits against the bundled scenario, and how it was run
    (scheme, backend or engine, base rate, horizon)."""
    head = scen.name + (f": {what}" if what else "")
    lines = []
    if failure is not None:
        when = failure.get("time_s")
        at = f" at t = {when:.6g} s" if isinstance(when, (int, float)) else ""
        lines.append(f"{head} — FAILED{at}: {failure_summary(failure)}")
    else:
        lines.append(head)
    edits, bundled = _edits(scen)
    if scen.description:
        lines.append(("bundled as: " if edits and bundled else "") + scen.description)
    if edits:
        lines.append(("edited: " if bundled else "its settings: ") + "; ".join(edits))
    if options is not None:
        h = options.step_size or scen.step_size
        stop = options.stop_time if options.stop_time is not None else scen.stop_time
        how = f"{options.backend} backend" if options.engine == "ours" else f"engine {options.engine}"
        lines.append(f"run: {options.scheme}, {how}, base rate {_hz(h)}, {stop:g} s")
    return wrap(lines)


# -- a run's tracking figure ----------------------------------------------------------------------------

@dataclass(frozen=True)
class TrackingData:
    """What ``tracking.png`` shows of a run: the index signals against time, their names, the title and
    the failure (the figure marks its time), and the planned horizon (a failed run's record ends early)."""

    time: np.ndarray
    position: np.ndarray
    reference: np.ndarray
    input: np.ndarray
    title: str
    names: tuple[str, str, str] = ("plant.x_meas", "trajectory.x_d", "controller.u")
    failure_time: float | None = None
    #: the component that failed
    failure_component: str = ""
    stop_time: float | None = None


#: a run with at least this many moves of its reference gets a zoom panel on the one with the largest error
ZOOM_MIN_MOVES = 3
#: a zoom over more than this share of the run shows what the full panel shows
ZOOM_MAX_SHARE = 0.25


def zoom_window(t: np.ndarray, reference: np.ndarray, e: np.ndarray) -> tuple[float, float] | None:
    """The interval a zoom panel shows, or None when the whole run reads at a glance: from the start of
    the move (a stretch where the reference changes) in which |e| is largest to the start of the next,
    when the reference moves at least :data:`ZOOM_MIN_MOVES` times and that interval is under
    :data:`ZOOM_MAX_SHARE` of the run."""
    if len(t) < 3:
        return None
    moving = np.concatenate(([False], np.diff(reference) != 0))
    starts = np.flatnonzero(moving & ~np.concatenate(([False], moving[:-1])))
    if len(starts) < ZOOM_MIN_MOVES:
        return None
    ae = np.abs(e)
    if not np.isfinite(ae).any():
        return None
    k = int(np.nanargmax(np.where(np.isfinite(ae), ae, -np.inf)))
    i = int(np.searchsorted(starts, k, side="right")) - 1
    lo = t[starts[i]] if i >= 0 else t[0]
    hi = t[starts[i + 1]] if i + 1 < len(starts) else t[-1]
    lo = max(t[0], lo - 0.05 * (hi - lo))  # the move's start in view, not on the frame
    if hi - lo >= ZOOM_MAX_SHARE * (t[-1] - t[0]) or hi <= lo:
        return None
    return float(lo), float(hi)


#: a run failing after at least this fraction of its horizon is drawn over the whole horizon, the rest
#: greyed; one failing earlier over what it recorded (the planned horizon would squeeze it to a line)
SHOW_HORIZON_AFTER = 0.2


def _show_horizon(data: TrackingData) -> bool:
    return (data.failure_time is not None and data.stop_time is not None and len(data.time) > 0
            and data.stop_time > data.failure_time >= SHOW_HORIZON_AFTER * data.stop_time)


def _mark_failure(axes, data: TrackingData) -> None:
    """A red line at the failure time on each time axis, labelled on the first; the planned rest of the
    run greyed (:data:`SHOW_HORIZON_AFTER`)."""
    if data.failure_time is None:
        return
    of = f" of {data.stop_time:g} s" if data.stop_time is not None and data.stop_time > data.failure_time else ""
    text = f"failed at {data.failure_time:.6g} s{of} ({data.failure_component or '?'})"
    for i, ax in enumerate(axes):
        ax.axvline(data.failure_time, color="tab:red", lw=1.2, ls="--", zorder=5, label=text if i == 0 else None)
        if _show_horizon(data):
            ax.axvspan(data.failure_time, data.stop_time, color="0.92", zorder=0,
                       label="not simulated" if i == 0 else None)
    if _show_horizon(data):
        axes[0].set_xlim(data.time[0], data.stop_time)


#: the largest |e| over this many times the run's typical |e| (its 75th percentile) hides the rest of the
#: error, in a zoom on its move too (the rest is under 1 % of the panel's height): the figure draws it
#: again with its y-range cut
PEAK_HIDES = 100.0


def error_band(e: np.ndarray) -> float | None:
    """The half-height of a second error panel when one peak hides the rest of the error: four times the
    75th percentile of |e| when the largest |e| exceeds :data:`PEAK_HIDES` times that; else None."""
    ae = np.abs(e[np.isfinite(e)])
    if ae.size < 3:
        return None
    typical = float(np.percentile(ae, 75))
    if typical <= 0.0 or float(ae.max()) <= PEAK_HIDES * typical:
        return None
    return 4.0 * typical


def tracking(data: TrackingData, out: Path | None = None) -> Path | Figure:
    """Draw ``tracking.png``: position and reference; the tracking error e = position − reference over
    the run, and a second error panel where the first hides it — with its y-range cut when one peak
    dwarfs the rest (:func:`error_band`), else zoomed on the move with the largest |e| for a run of many
    moves (:func:`zoom_window`); the control input; the failure marked. Lengths in µm, mm or m by their
    range. Saved to ``out`` (returns the path), else the figure is returned."""
    t, x, r, u = (np.asarray(a, dtype=float) for a in (data.time, data.position, data.reference, data.input))
    e = x - r
    # one peak that dwarfs the rest hides it in a zoom on its own move too: the cut y-range shows the rest
    band = error_band(e)
    zoom = zoom_window(t, r, e) if band is None else None
    second = zoom is not None or band is not None
    fig = Figure(figsize=(8, 8.8 if second else 7.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4 if second else 3, 1, height_ratios=[1, 1.2, 1.2, 1] if second else [1, 1.3, 1])
    ax_x, ax_e, ax_u = axes[0], axes[1], axes[-1]
    time_axes = [ax_x, ax_e, ax_u]
    for ax in (ax_e, ax_u):
        ax.sharex(ax_x)
    pos_name, ref_name, u_name = data.names

    f, unit = length_scale(np.concatenate([x, r]))
    ax_x.plot(t, r * f, lw=1.0, color="0.35", ls="--", label=quantity(ref_name).name)
    ax_x.plot(t, x * f, lw=0.8, color="tab:blue", label=quantity(pos_name).name)
    ax_x.set_ylabel(f"position [{unit}]")

    fe, eunit = length_scale(e)
    ax_e.plot(t, e * fe, lw=0.6, color="tab:blue")
    ax_e.set_ylabel(f"tracking error e [{eunit}]")
    ax_e.set_title(f"e = {pos_name} − {ref_name}", fontsize=8, loc="left")
    if zoom is not None:
        ax_z = axes[2]
        lo, hi = zoom
        ax_e.axvspan(lo, hi, color="tab:orange", alpha=0.2, lw=0)
        sel = (t >= lo) & (t <= hi)
        fz, zunit = length_scale(e[sel])
        ax_z.plot(t[sel], e[sel] * fz, lw=0.8, color="tab:orange")
        ax_z.set_xlim(lo, hi)
        ax_z.set_ylabel(f"e, zoomed [{zunit}]")
        ax_z.set_title(f"zoom (shaded above): {lo:.4g}–{hi:.4g} s, the move with the largest |e|", fontsize=8,
                       loc="left")
        ax_z.set_xlabel("time [s]", fontsize=8)
        if data.failure_time is not None and lo <= data.failure_time <= hi:
            ax_z.axvline(data.failure_time, color="tab:red", lw=1.2, ls="--")
    elif band is not None:
        ax_b = axes[2]
        ax_b.sharex(ax_x)
        time_axes.insert(2, ax_b)
        fb, bunit = length_scale([band])
        k = int(np.nanargmax(np.abs(e)))
        ax_b.plot(t, e * fb, lw=0.6, color="tab:orange")
        ax_b.set_ylim(-band * fb, band * fb)
        ax_b.set_ylabel(f"e, y-range cut [{bunit}]")
        ax_b.set_title(f"e within ±{band * fb:.3g} {bunit}: the peak of {e[k] * fe:.3g} {eunit} at "
                       f"{t[k]:.4g} s is off this scale", fontsize=8, loc="left")

    ax_u.plot(t, u, lw=0.6, color="tab:red")
    ax_u.set_ylabel(f"control input [{unit_text(quantity(u_name).unit) or '–'}]")
    ax_u.set_title(u_name, fontsize=8, loc="left")
    ax_u.set_xlabel("time [s]")
    _mark_failure(time_axes, data)
    ax_x.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=7, ncol=4, frameon=False,
                borderaxespad=0.2)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    for ax in time_axes[:-1]:
        ax.tick_params(labelbottom=False)
    fig.suptitle(data.title, fontsize=9)
    if out is None:
        return fig
    fig.savefig(out, dpi=120)
    return out


# -- any recorded signals -------------------------------------------------------------------------------

def match_signals(patterns: Sequence[str], columns: Sequence[str]) -> list[str]:
    """The columns the glob ``patterns`` name (``plant.*``, ``controller.u``), in the order of the
    patterns, each once; a pattern that matches nothing is refused, with the closest names."""
    chosen: list[str] = []
    problems = []
    for pat in patterns:
        hits = [c for c in columns if fnmatch.fnmatchcase(c, pat)]
        if not hits:
            close = difflib.get_close_matches(pat, columns, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else \
                f"; recorded: {', '.join(columns[:12])}{' …' if len(columns) > 12 else ''}"
            problems.append(f"signal {pat!r}: no recorded signal matches{hint}")
        chosen += [c for c in hits if c not in chosen]
    if problems:
        raise ConfigurationError(problems)
    return chosen


def signals_plot(time: np.ndarray, signals: Mapping[str, np.ndarray], title: str, out: Path | None = None,
                 failure_time: float | None = None, failure_component: str = "") -> Figure | Path:
    """Signals against time, one panel per unit (signals of one unit share it, each in the legend by its
    name and description; lengths in µm, mm or m); the failure time marked. Saved to ``out`` (returns
    the path), else the figure is returned."""
    groups: dict[str, list[str]] = {}
    for name in signals:
        groups.setdefault(quantity(name).unit, []).append(name)
    n = len(groups)
    fig = Figure(figsize=(8, 1.2 + 2.1 * n), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    t = np.asarray(time, dtype=float)
    for ax, (unit, names) in zip(axes, groups.items()):
        values = [np.asarray(signals[k], dtype=float) for k in names]
        f, shown = length_scale(np.concatenate(values)) if unit == "m" else (1.0, unit)
        for k, v in zip(names, values):
            ax.plot(t, v * f, lw=0.8, label=quantity(k).name)
        ax.set_ylabel(f"{_DIMENSIONS.get(unit, 'value')} [{unit_text(shown) or '–'}]")
        ax.legend(loc="upper right", fontsize=7)
        ax.grid(True, alpha=0.3)
        if failure_time is not None:
            ax.axvline(failure_time, color="tab:red", lw=1.2, ls="--")
    if failure_time is not None:
        axes[0].text(failure_time, 1.0, f" failed at {failure_time:.6g} s ({failure_component or '?'})",
                     color="tab:red", fontsize=7,
                     transform=axes[0].get_xaxis_transform(), va="bottom", ha="left")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=9)
    if out is None:
        return fig
    fig.savefig(out, dpi=120)
    return out


def read_run_folder(folder: Path, patterns: Sequence[str]) -> tuple[np.ndarray, dict[str, np.ndarray], dict | None]:
    """The time, the signals the glob ``patterns`` name and the failure (or None) of a run folder's
    ``results.csv`` and ``failure.json``."""
    import json

    folder = Path(folder)
    csv = folder / "results.csv"
    if not csv.is_file():
        raise ConfigurationError([f"plot {folder}: no results.csv there (a folder `orchestrate run` wrote)"])
    with open(csv, encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    if not header or header[0] != "time":
        raise ConfigurationError([f"plot {csv}: not a results.csv of orchestrate (its first column is not time)"])
    names = match_signals(patterns, header[1:])
    cols = [0] + [header.index(c) for c in names]
    try:
        data = np.loadtxt(csv, delimiter=",", skiprows=1, usecols=cols, ndmin=2)
    except ValueError as e:
        raise ConfigurationError([f"plot {csv}: not readable as numbers ({e})"]) from None
    failure = None
    if (folder / "failure.json").is_file():
        failure = json.loads((folder / "failure.json").read_text(encoding="utf-8"))
    return data[:, 0], {c: data[:, i + 1] for i, c in enumerate(names)}, failure


def failure_summary(failure: Mapping[str, Any]) -> str:
    """``component: what happened``, the first clause of the failure's message (the rest is advice, in
    failure.json), at most 160 characters."""
    comp = str(failure.get("component", "?"))
    lines = str(failure.get("message", "")).strip().splitlines()
    text = lines[0].split("; ")[0] if lines else ""
    text = text.removeprefix(f"{comp}: ")
    return f"{comp}: " + (text if len(text) <= 160 else text[:159] + "…")


def failure_marker(failure: Mapping[str, Any] | None) -> tuple[float | None, str]:
    """(time, component) of a failure, for its marker; (None, "") without a failure or its time."""
    if failure is None or not isinstance(failure.get("time_s"), (int, float)):
        return None, ""
    return float(failure["time_s"]), str(failure.get("component", "?"))


def plot_run_folder(folder: Path, patterns: Sequence[str], out: Path) -> Path:
    """``orchestrate plot RUN_DIR SIGNAL…``: the signals of a run folder into ``out``."""
    t, signals, failure = read_run_folder(folder, patterns)
    when, text = failure_marker(failure)
    lines = [f"{Path(folder).name}: {', '.join(signals)}"]
    if failure is not None:
        lines.append(f"FAILED{' at t = %.6g s' % when if when is not None else ''}: {failure_summary(failure)}")
    return signals_plot(t, signals, wrap(lines), out, when, text)


# -- a sweep's and a tuning's figures -------------------------------------------------------------------

def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _sweep_quantity(key: str, signals: Sequence[Mapping[str, Any]]) -> Quantity:
    """A sweep key's name and unit; a signal entry's value says from when it holds (the spec's signal,
    else the scenario's)."""
    q = quantity(key)
    parts = key.split(".")
    if key.startswith("signal.") and len(parts) == 5 and parts[3] == "values":
        target, i = f"{parts[1]}.{parts[2]}", int(parts[4])
        sig = next((s for s in signals if s.get("target") == target), None)
        if sig is not None and i < len(sig.get("times", ())):
            return Quantity(f"{target} from t = {float(sig['times'][i]):g} s", q.unit)
    return q


def _with_unit(v: Any, unit: str) -> str:
    text = f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)
    u = unit_text(unit)
    return f"{text} {u}" if u and u != "–" else text


_MARKERS = ("o", "s", "^", "D", "v", "P", "X")


def summary_plot(spec, rows: list[dict], path: Path) -> Path | None:
    """Each metric against the first swept parameter, one line per value of the second (grid), or a
    scatter coloured by it (Monte Carlo); axes and legend by name and unit (:func:`quantity`)."""
    keys = spec.keys
    ok = [r for r in rows if r["status"] == "ok"]
    if not keys or not ok:
        return None
    signals = [s for s in spec.signals if isinstance(s, Mapping)]
    if not signals:
        from orchestrate import scenario as scenario_mod

        try:
            scen = scenario_mod.load(spec.scenario)
        except scenario_mod.ScenarioError:
            scen = None
        signals = [] if scen is None else [{"target": s.target, "times": s.times} for s in scen.signals]
    x_key, c_key = keys[0], (keys[1] if len(keys) > 1 else None)
    xq = _sweep_quantity(x_key, signals)
    cq = _sweep_quantity(c_key, signals) if c_key is not None else None
    fig = Figure(figsize=(5.5 * len(spec.metrics), 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(spec.metrics), squeeze=False)[0]
    for ax, metric in zip(axes, spec.metrics):
        if c_key is not None and c_key in spec.grid and not spec.random:
            for i, cv in enumerate(spec.grid[c_key]):
                pts = sorted((_number(r[x_key]), _number(r.get(metric))) for r in ok
                             if _number(r[c_key]) == _number(cv))
                if pts:  # markers shrinking line by line: lines that coincide stay visible
                    ax.plot(*zip(*pts), marker=_MARKERS[i % len(_MARKERS)], ms=max(3.0, 8.0 - i),
                            mfc="none" if i % 2 else None, label=_with_unit(cv, cq.unit))
            ax.legend(title=axis_label(cq), fontsize=7, title_fontsize=7)
        else:
            xs = [_number(r[x_key]) for r in ok]
            ys = [_number(r.get(metric)) for r in ok]
            if c_key is not None:
                sc = ax.scatter(xs, ys, c=[_number(r[c_key]) for r in ok], cmap="viridis", s=18)
                fig.colorbar(sc, ax=ax, label=axis_label(cq))
            else:
                ax.scatter(xs, ys, s=18)
        ax.set_xlabel(axis_label(xq))
        ax.set_ylabel(axis_label(metric))
        ax.grid(True, alpha=0.3)
    failed = sum(r["status"] == "failed" for r in rows)
    counts = f"{len(ok)} runs ok" + (f", {failed} failed (not drawn)" if failed else "")
    stop = f", {spec.stop_time:g} s each" if spec.stop_time is not None else ""
    fig.suptitle(wrap([f"sweep {spec.name} on {Path(spec.scenario).stem}: {counts}{stop}", spec.description],
                      width=int(TITLE_WIDTH * len(spec.metrics) * 5.5 / 8)), fontsize=9)
    fig.savefig(path, dpi=110)
    return path


def pareto_plot(spec, rows: Sequence[Mapping[str, Any]], front: Sequence[Mapping[str, Any]],
                reference: Mapping[str, Any] | None, chosen: Mapping[str, Any] | None, path: Path,
                objective_index: str) -> Path:
    """Objective against Cu: every feasible simulated trial, the front, the reference and chosen points;
    the axes say the index (``objective_index``, the metric the objective is, e.g. ``eM_um``), its unit
    and how the conditions are aggregated."""
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    feas = [r for r in rows if str(r.get("feasible")) == "1"]
    unsafe = [r for r in rows if r["status"] == "ok" and str(r.get("feasible")) != "1"]
    ax.scatter([_number(r["Cu"]) for r in feas], [_number(r["objective"]) for r in feas], s=14, c="0.6",
               label=f"feasible trials ({len(feas)})")
    if unsafe:
        ax.scatter([_number(r["Cu"]) for r in unsafe], [_number(r["objective"]) for r in unsafe], s=14, marker="x",
                   c="tab:orange", label=f"|u_demand| > u_limit ({len(unsafe)})")
    if front:
        ax.plot([_number(r["Cu"]) for r in front], [_number(r["objective"]) for r in front], "-o", c="tab:blue",
                ms=4, label=f"Pareto front ({len(front)})")
    if reference is not None and reference.get("status") == "ok":
        ax.plot(_number(reference["Cu"]), _number(reference["objective"]), "*", c="tab:red", ms=14,
                label="the scenario's gains (trial 0)")
    if chosen is not None:
        ax.plot(_number(chosen["Cu"]), _number(chosen["objective"]), "D", mfc="none", mec="k", ms=10,
                label=f"chosen (trial {chosen['trial']})")
    n_inf = sum(r["status"] == "infeasible" for r in rows)
    n = len(spec.conditions)
    obj, cu = quantity(objective_index), quantity("Cu")
    if spec.aggregate == "ratio":
        ax.set_xlabel(f"{cu.name}, worst ratio to the scenario's gains' over {n} conditions [–]")
        ax.set_ylabel(f"{obj.name}, worst ratio to the scenario's gains' [–]")
    else:
        ax.set_xlabel(f"{cu.name}, {spec.aggregate} over {n} conditions [–]")
        ax.set_ylabel(f"{obj.name}, {spec.aggregate} over {n} conditions [{unit_text(obj.unit)}]")
    ax.set_title(wrap([f"tune {spec.scenario.name}: {len(rows)} trials, {n_inf} infeasible by design (not "
                       f"simulated), {spec.stop_time:g} s runs"], width=80), fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return path

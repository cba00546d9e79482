"""``orchestrate identify``: offline identification experiments on the plant (spec §4.5, §4.6).

(a) Chapter 4: open-loop square-wave records (Table 4.1) on the reference plant, least squares on
filtered regressors for theta_k = [m, B, Fsc, d0]/Kf, per record and as the mean of 1 s segments, then
the same with the 9.06 kg load to recover Kf. (b) Chapter 6 (never carried out in the thesis): the LuGre
procedure — velocity–friction curve from a PI velocity loop at constant speeds, both directions, then
small pre-sliding steps — on a LuGre plant with the nm-resolution encoder.

The experiments drive the Plant FMU through fmpy by default (``--backend core``: the same core
in-process); the estimates are printed next to the plant's true parameters and saved to
``identify.json``.
"""
from __future__ import annotations

import json
from pathlib import Path

from fmus.plant.model import LinearMotor
from orchestrate import progress
from orchestrate.outputs import write_text
from orchestrate.identify import procedures as ident

__all__ = ["FmuPlant", "LOAD_KG", "LUGRE_PLANT", "run", "table"]

LOAD_KG = 9.06
#: the nm stage of spec §1.4 for the LuGre procedure (the plant's physical LuGre defaults)
LUGRE_PLANT = {"friction_model": "lugre", "encoder_resolution": 1e-9}


class FmuPlant:
    """A ``step(u) -> x_meas`` callable over the Plant FMU, for the identification procedures."""

    def __init__(self, path: Path, params: dict, h: float = ident.H):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(path))
        self._vars = {v.name: v for v in md.modelVariables}
        self._slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
        self._slave.instantiate(loggingOn=False)
        self._slave.setupExperiment(startTime=0.0)
        for name, value in params.items():
            v = self._vars[name]
            {"Real": self._slave.setReal, "Integer": self._slave.setInteger,
             "Boolean": self._slave.setBoolean, "String": self._slave.setString}[v.type]([v.valueReference], [value])
        self._slave.enterInitializationMode()
        self._slave.exitInitializationMode()
        self._u, self._x = [self._vars["u"].valueReference], [self._vars["x_meas"].valueReference]
        self._h, self._k = h, 0
        self.x0 = self._slave.getReal(self._x)[0]

    def __call__(self, u: float) -> float:
        self._slave.setReal(self._u, [u])
        self._slave.doStep(self._k * self._h, self._h)
        self._k += 1
        return self._slave.getReal(self._x)[0]

    def close(self) -> None:
        self._slave.terminate()
        self._slave.freeInstance()


def _factory(params: dict, backend: str, fmu_dir: Path, live: list):
    if backend == "core":
        return ident.factory(**params)

    def make():
        p = FmuPlant(fmu_dir / "Plant.fmu", params)
        live.append(p)
        return p, p.x0
    return make


def run(out: Path | None, backend: str = "fmu", fmu_dir: Path | None = None, parts=("ch4", "lugre")) -> dict:
    from orchestrate.scenario import fmu_dir as default_fmu_dir

    fmu_dir = fmu_dir or default_fmu_dir()
    live: list[FmuPlant] = []
    result: dict = {"backend": backend}
    bar = progress.task(len(parts), "identify", "parts")
    try:
        if "ch4" in parts:
            bar.update(0, note="ch4: square-wave least squares, unloaded and loaded")
            base = LinearMotor().cfg
            loaded = {"m": base.m + LOAD_KG}
            r = ident.chapter4(_factory({}, backend, fmu_dir, live), _factory(loaded, backend, fmu_dir, live),
                               dm=LOAD_KG)
            truth = {"unloaded": {"m": base.m, "B": base.B, "Fsc": base.Fsc, "d0": base.d0},
                     "loaded": {"m": base.m + LOAD_KG, "B": base.B, "Fsc": base.Fsc, "d0": base.d0}}
            result["ch4"] = {"Kf": {"estimate": r["Kf"], "true": base.Kf},
                             **{load: {k: {"estimate": r[load][k], "true": truth[load][k],
                                           "range": list(r["ranges"][load][k])} for k in truth[load]}
                                for load in ("unloaded", "loaded")},
                             "theta_k": {f"{load}/{kind}": {"record": list(map(float, rec["theta_k"])),
                                                            "segment_mean": list(map(float, rec["theta_k_mean"]))}
                                         for (load, kind), rec in r["records"].items()}}
            bar.update(1)
        if "lugre" in parts:
            bar.update(0, note="lugre: the LuGre procedure")
            c = LinearMotor(**LUGRE_PLANT).cfg
            r = ident.lugre(_factory(LUGRE_PLANT, backend, fmu_dir, live), c.Kf, m=c.m)
            truth = {"Fc": c.sigma0 * c.alpha0, "Fs": c.sigma0 * (c.alpha0 + c.alpha1), "v_s": c.v_s,
                     "alpha2": c.alpha2, "sigma0": c.sigma0, "sigma1": c.sigma1, "alpha0": c.alpha0,
                     "alpha1": c.alpha1, "d0": c.d0}
            result["lugre"] = {k: {"estimate": r["nominal"][k], "true": truth[k],
                                   "range": list(r["range"][k]) if k in r["range"] else None} for k in truth}
            bar.update(1)
    finally:
        bar.close()
        for p in live:
            p.close()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "identify.json", json.dumps(result, indent=2) + "\n")
    return result


def table(result: dict) -> str:
    lines = []
    if "ch4" in result:
        r = result["ch4"]
        lines.append("Chapter 4 (§4.5): square-wave least squares, 1 s-segment means of the 'normal' input")
        lines.append(f"  Kf      estimate {r['Kf']['estimate']:10.4g}   true {r['Kf']['true']:10.4g}   "
                     f"error {100 * (r['Kf']['estimate'] / r['Kf']['true'] - 1):+6.2f} %")
        for load in ("unloaded", "loaded"):
            for k, v in r[load].items():
                err = 100 * (v["estimate"] / v["true"] - 1) if v["true"] else float("nan")
                lines.append(f"  {load:9s} {k:4s} estimate {v['estimate']:10.4g}   true {v['true']:10.4g}   "
                             f"error {err:+6.2f} %   range [{v['range'][0]:.4g}, {v['range'][1]:.4g}]")
    if "lugre" in result:
        lines.append("LuGre (§4.6): velocity–friction curve + pre-sliding steps, nm encoder")
        for k, v in result["lugre"].items():
            err = 100 * (v["estimate"] / v["true"] - 1) if v["true"] else float("nan")
            rng = f"   range [{v['range'][0]:.4g}, {v['range'][1]:.4g}]" if v["range"] else ""
            lines.append(f"  {k:7s} estimate {v['estimate']:10.4g}   true {v['true']:10.4g}   error {err:+6.2f} %{rng}")
    return "\n".join(lines)

"""An exported archive runs the scenario's system in a tool that applies none of its bindings: each FMU with
bound values is a variant whose own defaults are those values (model description start values and the
parameter defaults resource it applies at instantiate)."""
from __future__ import annotations

import json
import logging
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from lxml import etree

from fmubuild.launcher import GUID_FILE
from fmus.fmi.variables import DEFAULTS_FILE
from helpers import unbound
from orchestrate import api, ssp, variant

pytestmark = pytest.mark.fmu

STOP = 2.0


def _members(archive: Path, tmp_path: Path) -> dict[str, Path]:
    out = tmp_path / "members"
    with zipfile.ZipFile(archive) as z:
        z.extractall(out, [n for n in z.namelist() if n.startswith("resources/")])
    return {p.name: p for p in (out / "resources").iterdir()}


@pytest.mark.parametrize("name, edits", [("ch2-p2p-dist1v-sdcarc", {"signal.plant.u_dist.times.1": 1.0}),
                                         ("ch5-lugre-set1", {}), ("ch5-lugre-cv", {}), ("ch3-p2p-mass-a", {})])
def test_the_archive_without_its_bindings_runs_the_scenario_bit_for_bit(fmu_dir, tmp_path, name, edits):
    """SDCARC on the LuGre stage with a scheduled disturbance (a Signal FMU; moved from 3 s to 1 s), LuGre
    ARC and SARC on the Ch. 5 LuGre plant, SARC_um with the RLS estimator: the archive's FMUs with no value
    set by the host give every recorded signal of the scenario's run, bit for bit."""
    scen = api.load(name)
    for key, value in edits.items():
        scen = scen.set(key, value)
    archive = api.export_ssp(scen, tmp_path / "x.ssp", stop_time=STOP, fmu_dir=fmu_dir)
    bare = api.simulate(unbound(archive, tmp_path / "bare.ssp"), record_all=True, plot=False)
    ours = api.simulate(scen, stop_time=STOP, fmu_dir=fmu_dir, record_all=True, plot=False)
    assert bare.ok and ours.ok and bare.steps == ours.steps == int(round(STOP / ours.scenario.step_size))
    assert not any(c.parameters for c in ssp.read(tmp_path / "bare.ssp").components)
    cols = [c for c in ours.record.columns if c in bare.record.columns]
    assert len(cols) >= len(ours.record.columns) - 1 > 15  # all but a scheduled input's own column
    assert [c for c in cols if not np.array_equal(bare[c], ours[c])] == []
    if name == "ch2-p2p-dist1v-sdcarc":  # the disturbance came from the Signal FMU's own schedule
        assert bare["signal_plant_u_dist.y"][-1] == 1.0


def test_without_the_variants_a_tool_applying_no_bindings_runs_another_system(fmu_dir, tmp_path):
    """The control: the same unbound archive with the built FMUs in it runs PID on the Coulomb-viscous plant."""
    name = "ch2-p2p-dist1v-sdcarc"
    archive = api.export_ssp(name, tmp_path / "x.ssp", stop_time=STOP, fmu_dir=fmu_dir)
    plain = {n: fmu_dir / f"{n.split('_')[0].removesuffix('.fmu')}.fmu" for n in _members(archive, tmp_path)}
    bare = api.simulate(unbound(archive, tmp_path / "bare.ssp", plain), record_all=True, plot=False)
    ours = api.simulate(name, stop_time=STOP, fmu_dir=fmu_dir, record_all=True, plot=False)
    assert bare.ok and np.max(np.abs(bare["plant.x"] - ours["plant.x"])) > 1e-6
    assert np.all(bare["signal_plant_u_dist.y"] == 0.0)  # the Signal FMU's default schedule


def test_the_variants_start_values_resource_and_guid(fmu_dir, tmp_path):
    """Every bound value is the start value in the variant's model description (a Real in its shortest
    round-trip text) and in its defaults resource; the variant has its own GUID, also in the launcher's GUID
    file; fmpy validates it clean; the same export twice gives the same files."""
    archive = api.export_ssp("ch2-p2p-dist1v-sdcarc", tmp_path / "x.ssp", stop_time=STOP, fmu_dir=fmu_dir)
    system = ssp.read(archive)
    members = _members(archive, tmp_path)
    assert sorted(members) == ["Controller.fmu", "Plant.fmu", "Signal.fmu", "Trajectory.fmu"]
    for comp in system.components:
        fmu = members[Path(comp.source).name]
        md = read_model_description(str(fmu))
        original = read_model_description(str(fmu_dir / f"{md.modelName}.fmu"))
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            defaults = json.loads(z.read(f"resources/{DEFAULTS_FILE}")) if comp.parameters else None
            guid_file = z.read(f"resources/{GUID_FILE}").decode().strip()
        assert guid_file == md.guid
        assert validate_fmu(str(fmu)) == [], comp.name
        if not comp.parameters:  # the trajectory: the built FMU as it is
            assert fmu.read_bytes() == (fmu_dir / f"{md.modelName}.fmu").read_bytes()
            continue
        assert md.guid != original.guid and f"resources/{DEFAULTS_FILE}" in names
        assert defaults == comp.parameters
        starts = {v.name: v.start for v in md.modelVariables}
        for n, value in comp.parameters.items():
            assert starts[n] == (repr(value) if isinstance(value, float) else
                                 str(value).lower() if isinstance(value, bool) else str(value)), (comp.name, n)
        unchanged = {v.name: v.start for v in original.modelVariables if v.name not in comp.parameters}
        assert {n: starts[n] for n in unchanged} == unchanged
    plant = read_model_description(str(members["Plant.fmu"]))
    assert {v.name: v.start for v in plant.modelVariables}["friction_model"] == "lugre"
    again = api.export_ssp("ch2-p2p-dist1v-sdcarc", tmp_path / "y.ssp", stop_time=STOP, fmu_dir=fmu_dir)
    with zipfile.ZipFile(archive) as a, zipfile.ZipFile(again) as b:
        assert {n: a.read(n) for n in a.namelist()} == {n: b.read(n) for n in b.namelist()}


def test_a_variant_alone_under_fmpy_is_the_fmu_with_those_start_values(fmu_dir, tmp_path):
    """fmpy's own master, no start value given: the plant variant of ch2-p2p-sdcarc (LuGre friction, force
    noise, ripple) gives the built Plant.fmu's run with the scenario's values set by the host, bit for bit,
    and fmi2Reset keeps the variant's values."""
    archive = api.export_ssp("ch2-p2p-sdcarc", tmp_path / "x.ssp", stop_time=STOP, fmu_dir=fmu_dir)
    plant = ssp.read(archive).component("plant")
    fmu = _members(archive, tmp_path)[Path(plant.source).name]
    outputs = ["x", "v", "x_meas", "F_fric"]
    run = dict(stop_time=0.2, step_size=0.0004, output_interval=0.0004, output=outputs, fmi_type="CoSimulation")
    variant_run = simulate_fmu(str(fmu), **run)
    host_set = simulate_fmu(str(fmu_dir / "Plant.fmu"), start_values=plant.parameters, **run)
    default = simulate_fmu(str(fmu_dir / "Plant.fmu"), **run)
    for n in outputs:
        assert np.array_equal(variant_run[n], host_set[n]), n
    assert np.max(np.abs(variant_run["x"] - default["x"])) > 1e-9  # the noise and ripple move it

    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(tmp_path / "u")),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    slave.instantiate()
    try:
        assert slave.getString([vr["friction_model"]]) == [b"lugre"]
        slave.reset()
        assert slave.getString([vr["friction_model"]]) == [b"lugre"]
        assert slave.getReal([vr["cogging_amplitude"]]) == [21.87]
    finally:
        slave.freeInstance()


@pytest.mark.parametrize("text, needle", [
    ('{"law": "nope"}', "resources/parameter_defaults.json: parameter 'law' = 'nope' is invalid: allowed one of"),
    ('{"no_such": 1}', "resources/parameter_defaults.json: parameter 'no_such' = 1 is invalid: allowed a "
                       "parameter of Controller"),
    ('[1, 2]', "resources/parameter_defaults.json holds a JSON list: allowed an object of parameter name -> value"),
    ('{"law": ', "resources/parameter_defaults.json is not valid JSON"),
])
def test_a_defaults_resource_that_cannot_apply_refuses_instantiation_naming_it(fmu_dir, tmp_path, capfd, caplog,
                                                                             text, needle):
    """The FMU does not instantiate; the host's logger gets the reason (where fmpy prints it, or the
    master's logger once one of its runs in this process registered it with the FMU binary)."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    where = Path(extract(str(fmu_dir / "Controller.fmu"), str(tmp_path / "u")))
    (where / "resources" / DEFAULTS_FILE).write_text(text)
    md = read_model_description(str(where / "modelDescription.xml"))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=str(where), modelIdentifier="Controller", instanceName="c")
    with pytest.raises(Exception, match="Failed to instantiate"):
        slave.instantiate(loggingOn=True)
    said = capfd.readouterr()
    assert needle in said.out + said.err + caplog.text, (said, caplog.text)


def test_an_fmu_that_declares_no_defaults_resource_is_archived_as_it_is_with_a_warning(fmu_dir, tmp_path, caplog):
    """A Plant.fmu whose model description lacks the declaration (as a third-party FMU): the archive holds
    it unchanged, the values in the bindings only, and the export names them."""
    foreign = tmp_path / "fmus"
    foreign.mkdir()
    for f in fmu_dir.glob("*.fmu"):
        (foreign / f.name).symlink_to(f)
    (foreign / "Plant.fmu").unlink()
    with zipfile.ZipFile(fmu_dir / "Plant.fmu") as zin, zipfile.ZipFile(foreign / "Plant.fmu", "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                root = etree.fromstring(data)
                root.remove(root.find("VendorAnnotations"))
                data = etree.tostring(root, xml_declaration=True, encoding="UTF-8")
            zout.writestr(info, data)
    assert not variant.accepts_defaults(zipfile.ZipFile(foreign / "Plant.fmu").read("modelDescription.xml"))
    with caplog.at_level(logging.WARNING, logger="orchestrate"):
        archive = api.export_ssp(api.load("ch2-p2p-pid").set("plant.m", 4.0), tmp_path / "x.ssp", stop_time=0.01,
                                 fmu_dir=foreign)
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert warned == ["export: component 'plant': its FMU Plant.fmu applies no parameter defaults resource, so "
                      "'m', 'Kf', 'encoder_resolution', 'friction_model', 'noise_std', 'force_noise_std', "
                      "'noise_seed', 'cogging_period', 'cogging_amplitude' are in the archive's bindings only: a tool "
                      "that applies no bindings runs the FMU's own start values"]
    with zipfile.ZipFile(archive) as z:
        assert z.read("resources/Plant.fmu") == (foreign / "Plant.fmu").read_bytes()
    with pytest.raises(variant.VariantError, match="declares no parameter defaults resource"):
        variant.write_variant(foreign / "Plant.fmu", tmp_path / "v.fmu", {"m": 4.0})


def test_an_archive_exported_again_keeps_its_defaults_and_takes_the_new_values(fmu_dir, tmp_path):
    first = api.export_ssp(api.load("ch2-p2p-sdcarc").set("plant.m", 4.0), tmp_path / "a.ssp", stop_time=STOP,
                           fmu_dir=fmu_dir)
    second = api.export_ssp(api.load(first).set("plant.noise_seed", 7), tmp_path / "b.ssp")
    plant = ssp.read(second).component("plant")
    with zipfile.ZipFile(second) as z, zipfile.ZipFile(z.open(plant.source)) as fmu:
        defaults = json.loads(fmu.read(f"resources/{DEFAULTS_FILE}"))
    assert defaults == plant.parameters and defaults["m"] == 4.0 and defaults["noise_seed"] == 7
    assert defaults["friction_model"] == "lugre"

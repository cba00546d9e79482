"""SSP 1.0 system structures: read and write .ssd files and .ssp archives.

Only what a flat co-simulation of FMUs needs: components (name, source FMU, inline parameter bindings),
connectors, connections with optional linear transformations, and DefaultExperiment. Files are
validated against the SSP 1.0 schema shipped with fmpy. fmpy's own reader is not used because it looks
for ``ssd:LinearTransformation`` (the schema puts it in the ``ssc`` namespace) and only reads archives.
"""
from __future__ import annotations

import io
import math
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

__all__ = ["Component", "Connection", "SystemStructure", "SSPError", "NS", "OMS_ANNOTATION", "PARAMETER_SET",
           "STEP_ANNOTATION", "parse_ssd", "read", "to_xml", "write_ssp"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
_SCHEMA = None
#: SSP 1.0 has no attribute for the communication step; the OSP annotation is the one libcosim reads
STEP_ANNOTATION = "com.opensimulationplatform"
#: OMSimulator takes a system's master algorithm and step only from its own annotation on the ``ssd:System``
#: (``oms:SimulationInformation/oms:FixedStepMaster``), reading the first ``ssc:Annotation`` there; without
#: it the import fails ("Unable to add System")
OMS_ANNOTATION = "org.openmodelica"
#: the name of every component's inline ParameterSet in written archives. One name for all: OSP libcosim
#: applies each component's first set whatever its name, while ecos applies only the sets of the one
#: name it is given (``init(parameter_set=...)``) and merges same-named sets across components
PARAMETER_SET = "initialValues"


class SSPError(ValueError):
    """A system structure is malformed; ``problems`` lists every problem found."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(problems) if len(problems) == 1 else
                         f"{source}: {len(problems)} problems:\n  - " + "\n  - ".join(problems))


@dataclass
class Connection:
    start_element: str
    start_connector: str
    end_element: str
    end_connector: str
    factor: float = 1.0
    offset: float = 0.0

    def __str__(self) -> str:
        return f"{self.start_element}.{self.start_connector}->{self.end_element}.{self.end_connector}"


@dataclass
class Component:
    name: str
    source: str
    #: name -> value (float, int, bool or str) from the inline ParameterBindings
    parameters: dict = field(default_factory=dict)
    #: connector name -> (kind, type) as declared in the .ssd (informative; the FMU is authoritative)
    connectors: dict = field(default_factory=dict)
    #: the component's own communication step [s] (multi-rate), the OSP annotation ``osp:StepSizeHint``
    #: OSP libcosim reads (it steps the component every floor(hint / base step) base steps); None: the
    #: system's step
    step_size_hint: float | None = None


@dataclass
class SystemStructure:
    name: str
    components: list[Component]
    connections: list[Connection]
    start_time: float | None = None
    stop_time: float | None = None
    step_size: float | None = None
    #: folder against which relative component sources are resolved
    base: Path | None = None

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


def _schema():
    global _SCHEMA
    if _SCHEMA is None:
        import fmpy.ssp.ssd as fmpy_ssd

        path = Path(fmpy_ssd.__file__).parent / "schema" / "SystemStructureDescription.xsd"
        _SCHEMA = etree.XMLSchema(file=str(path))
    return _SCHEMA


def _value(elem) -> object:
    for tag, conv in (("Real", float), ("Integer", int), ("Boolean", lambda s: s.strip().lower() == "true"),
                      ("String", str), ("Enumeration", str)):
        node = elem.find(f"ssv:{tag}", NS)
        if node is not None:
            return conv(node.get("value"))
    raise ValueError("no value")


def parse_ssd(data: bytes, source: str, base: Path | None = None) -> SystemStructure:
    try:
        root = etree.fromstring(data)
    except etree.XMLSyntaxError as e:
        raise SSPError(source, [f"not well-formed XML: {e}"]) from None
    schema = _schema()
    if not schema.validate(root):
        raise SSPError(source, [f"line {e.line}: {e.message}" for e in schema.error_log])
    system = root.find("ssd:System", NS)
    problems = []
    components = []
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        comp = Component(name=c.get("name"), source=c.get("source"))
        for conn in c.findall("ssd:Connectors/ssd:Connector", NS):
            typ = next((child.tag.split("}")[1] for child in conn), None)
            comp.connectors[conn.get("name")] = (conn.get("kind"), typ)
        for b in c.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            if b.get("source"):
                problems.append(f"component '{comp.name}': external parameter files (source="
                                f"'{b.get('source')}') are not supported; inline the ParameterSet")
            for p in b.findall("ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/ssv:Parameter", NS):
                try:
                    comp.parameters[p.get("name")] = _value(p)
                except (TypeError, ValueError):
                    problems.append(f"component '{comp.name}': parameter '{p.get('name')}' has no valid value")
        hint = c.find(f"ssd:Annotations/ssc:Annotation[@type='{STEP_ANNOTATION}']/osp:StepSizeHint", NS)
        if hint is not None:
            try:
                comp.step_size_hint = float(hint.get("value"))
            except (TypeError, ValueError):
                comp.step_size_hint = None
            if comp.step_size_hint is None or not (math.isfinite(comp.step_size_hint) and comp.step_size_hint > 0):
                problems.append(f"component '{comp.name}': osp:StepSizeHint value = {hint.get('value')!r}: allowed a "
                                "finite step > 0 s")
        components.append(comp)
    names = [c.name for c in components]
    for dup in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"component name '{dup}' is used more than once")
    if system.findall("ssd:Elements/ssd:System", NS):
        problems.append("nested systems are not supported; flatten the system")
    connections = []
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        lt = c.find("ssc:LinearTransformation", NS)
        if lt is None:
            lt = c.find("ssd:LinearTransformation", NS)
        if c.get("startElement") is None or c.get("endElement") is None:
            problems.append(f"connection {c.get('startConnector')}->{c.get('endConnector')}: system-level "
                            "connectors are not supported; give startElement and endElement")
            continue
        factor = offset = None
        try:
            factor = float(lt.get("factor", 1.0)) if lt is not None else 1.0
            offset = float(lt.get("offset", 0.0)) if lt is not None else 0.0
        except ValueError:
            pass
        if factor is None or offset is None or not (math.isfinite(factor) and math.isfinite(offset)):
            problems.append(f"connection {c.get('startElement')}.{c.get('startConnector')}->{c.get('endElement')}."
                            f"{c.get('endConnector')}: LinearTransformation factor = {lt.get('factor')!r}, offset = "
                            f"{lt.get('offset')!r}: allowed finite numbers")
            continue
        connections.append(Connection(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
                                      c.get("endConnector"), factor, offset))
    if problems:
        raise SSPError(source, problems)
    de = root.find("ssd:DefaultExperiment", NS)
    start = float(de.get("startTime")) if de is not None and de.get("startTime") else None
    stop = float(de.get("stopTime")) if de is not None and de.get("stopTime") else None
    step = None
    if de is not None:
        fs = de.find(f"ssd:Annotations/ssc:Annotation[@type='{STEP_ANNOTATION}']/osp:Algorithm/"
                     "osp:FixedStepAlgorithm", NS)
        if fs is not None and fs.get("baseStepSize"):
            step = float(fs.get("baseStepSize"))
    return SystemStructure(system.get("name"), components, connections, start, stop, step, base)


def read(path: str | Path) -> SystemStructure:
    """Read a plain .ssd file or an .ssp archive (its SystemStructure.ssd, sources relative to the archive)."""
    path = Path(path)
    if not path.exists():
        raise SSPError(str(path), ["file does not exist"])
    if path.suffix == ".ssp":
        try:
            with zipfile.ZipFile(path) as zf:
                data = zf.read("SystemStructure.ssd")
        except KeyError:
            raise SSPError(str(path), ["archive has no SystemStructure.ssd"]) from None
        except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError) as e:
            # not a zip, empty, truncated or a bad CRC: zipfile says which
            raise SSPError(str(path), [f"not a readable SSP (zip) archive: {e}"]) from None
        return parse_ssd(data, str(path), base=None)
    return parse_ssd(path.read_bytes(), str(path), base=path.parent)


def _ssv_value(parent, value) -> None:
    if isinstance(value, bool):
        etree.SubElement(parent, f"{{{NS['ssv']}}}Boolean", value=str(value).lower())
    elif isinstance(value, int):
        etree.SubElement(parent, f"{{{NS['ssv']}}}Integer", value=str(value))
    elif isinstance(value, float):
        etree.SubElement(parent, f"{{{NS['ssv']}}}Real", value=repr(value))
    else:
        etree.SubElement(parent, f"{{{NS['ssv']}}}String", value=str(value))


def to_xml(system: SystemStructure, connector_kinds: dict[str, dict[str, tuple[str, str]]] | None = None) -> bytes:
    """Serialize to a schema-valid .ssd. ``connector_kinds``: component -> connector -> (kind, type)."""
    ssd, ssc, ssv = NS["ssd"], NS["ssc"], NS["ssv"]
    root = etree.Element(f"{{{ssd}}}SystemStructureDescription", nsmap=NS, version="1.0", name=system.name)
    sysel = etree.SubElement(root, f"{{{ssd}}}System", name=system.name)
    elements = etree.SubElement(sysel, f"{{{ssd}}}Elements")
    for comp in system.components:
        c = etree.SubElement(elements, f"{{{ssd}}}Component", name=comp.name, source=comp.source,
                             type="application/x-fmu-sharedlibrary")
        kinds = (connector_kinds or {}).get(comp.name) or comp.connectors
        if kinds:
            conns = etree.SubElement(c, f"{{{ssd}}}Connectors")
            for name, (kind, typ) in kinds.items():
                cn = etree.SubElement(conns, f"{{{ssd}}}Connector", name=name, kind=kind)
                etree.SubElement(cn, f"{{{ssc}}}{typ or 'Real'}")
        if comp.parameters:
            pb = etree.SubElement(etree.SubElement(c, f"{{{ssd}}}ParameterBindings"), f"{{{ssd}}}ParameterBinding")
            pv = etree.SubElement(pb, f"{{{ssd}}}ParameterValues")
            ps = etree.SubElement(pv, f"{{{ssv}}}ParameterSet", version="1.0", name=PARAMETER_SET)
            params = etree.SubElement(ps, f"{{{ssv}}}Parameters")
            for name, value in comp.parameters.items():
                _ssv_value(etree.SubElement(params, f"{{{ssv}}}Parameter", name=name), value)
        if comp.step_size_hint is not None:
            ann = etree.SubElement(etree.SubElement(c, f"{{{ssd}}}Annotations"), f"{{{ssc}}}Annotation",
                                   type=STEP_ANNOTATION)
            etree.SubElement(ann, f"{{{NS['osp']}}}StepSizeHint", value=repr(comp.step_size_hint))
    if system.connections:
        conns = etree.SubElement(sysel, f"{{{ssd}}}Connections")
        for k in system.connections:
            cn = etree.SubElement(conns, f"{{{ssd}}}Connection", startElement=k.start_element,
                                  startConnector=k.start_connector, endElement=k.end_element,
                                  endConnector=k.end_connector)
            if k.factor != 1.0 or k.offset != 0.0:
                etree.SubElement(cn, f"{{{ssc}}}LinearTransformation", factor=repr(k.factor), offset=repr(k.offset))
    if system.step_size is not None:
        # OMSimulator's fixed-step master ("oms-ma"): every component steps by the system's step
        ann = etree.SubElement(etree.SubElement(sysel, f"{{{ssd}}}Annotations"), f"{{{ssc}}}Annotation",
                               type=OMS_ANNOTATION)
        info = etree.SubElement(etree.SubElement(ann, f"{{{NS['oms']}}}Annotations"),
                                f"{{{NS['oms']}}}SimulationInformation")
        etree.SubElement(info, f"{{{NS['oms']}}}FixedStepMaster", description="oms-ma",
                         stepSize=repr(system.step_size))
    if system.start_time is not None or system.stop_time is not None:
        attrs = {}
        if system.start_time is not None:
            attrs["startTime"] = repr(system.start_time)
        if system.stop_time is not None:
            attrs["stopTime"] = repr(system.stop_time)
        de = etree.SubElement(root, f"{{{ssd}}}DefaultExperiment", **attrs)
        if system.step_size is not None:
            ann = etree.SubElement(etree.SubElement(de, f"{{{ssd}}}Annotations"), f"{{{ssc}}}Annotation",
                                   type=STEP_ANNOTATION)
            alg = etree.SubElement(ann, f"{{{NS['osp']}}}Algorithm")
            etree.SubElement(alg, f"{{{NS['osp']}}}FixedStepAlgorithm", baseStepSize=repr(system.step_size))
    data = etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8")
    _schema().assertValid(etree.fromstring(data))
    return data


def write_ssp(system: SystemStructure, fmu_files: dict[str, Path], out: Path, **kw) -> Path:
    """Write a self-contained .ssp: SystemStructure.ssd plus resources/<file>.fmu for every component."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, path in fmu_files.items():
            zf.write(path, f"resources/{Path(path).name}")
        zf.writestr("SystemStructure.ssd", to_xml(system, **kw))
    out.write_bytes(buf.getvalue())
    return out

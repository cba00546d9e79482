"""FMU variants: one of this project's FMUs with other parameter values as its own defaults.

An exported archive (:mod:`orchestrate.export`) holds, for each component with bound parameters, a variant
of its FMU whose defaults are the bound values: the start values of its model description, and the
parameter defaults resource (``resources/parameter_defaults.json``, :mod:`fmus.fmi.variables`) that the
FMU applies at fmi2Instantiate and fmi2Reset. A tool that applies none of the archive's bindings (one that
drops ``ssv:String`` values, one given no parameter set name, one that drops Enumerations) so runs the
scenario's system; a tool that applies them sets the same values again.

Only an FMU whose model description declares the resource (``VendorAnnotations``, tool ``SARC-FMI``) gets
a variant: another FMU would ignore the file, and start values rewritten in its model description would
describe values it does not use.

A variant is another model description, so it has its own GUID: a name-based UUID (uuid5) of the
original GUID and the values, so that exporting one scenario twice writes the same FMUs. The launcher's
copy of the GUID (``resources/fmu_guid.txt``, which it checks against the host's ``fmuGUID``) says the
same. Every other file of the FMU is copied as it is.
"""
from __future__ import annotations

import json
import uuid
import zipfile
from pathlib import Path
from typing import Any

from lxml import etree

from fmubuild.launcher import GUID_FILE
from fmus.fmi.variables import DEFAULTS_FILE, DEFAULTS_TOOL, DefaultsError, parse_defaults

__all__ = ["VariantError", "accepts_defaults", "write_variant"]

MODEL_DESCRIPTION = "modelDescription.xml"
#: zlib level of the copied members: a variant is packed again inside the .ssp archive; level 1 takes
#: 0.5 s for a 15 MB FMU where the default level takes 3.5 s, for a file 4 % larger (docs/decisions.md)
COMPRESS_LEVEL = 1
_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")


class VariantError(ValueError):
    """An FMU variant cannot be written (an FMU that declares no defaults resource, a value that is no
    parameter of it)."""


def accepts_defaults(model_description: bytes) -> bool:
    """Whether the FMU of ``model_description`` (the text of its modelDescription.xml) applies the parameter
    defaults resource."""
    return _declares(etree.fromstring(model_description))


def _declares(root) -> bool:
    return root.find(f"VendorAnnotations/Tool[@name='{DEFAULTS_TOOL}']/ParameterDefaults"
                     f"[@resource='{DEFAULTS_FILE}']") is not None


def _start(value: Any, fmi_type: str) -> str:
    """``value`` as a start attribute of type ``fmi_type``: a Real as the shortest text that reads back
    as the same double."""
    if fmi_type == "Real":
        return repr(float(value))
    if fmi_type == "Boolean":
        return "true" if value else "false"
    if fmi_type in ("Integer", "Enumeration"):
        return str(int(value))
    return str(value)


def _member(name: str, date_time: tuple, external_attr: int) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time)
    info.compress_type, info.external_attr = zipfile.ZIP_DEFLATED, external_attr
    return info


def write_variant(src: Path, dest: Path, values: dict[str, Any]) -> str:
    """Write ``dest``: the FMU ``src`` whose parameters default to ``values`` (name -> value in the Python
    type of the variable's FMI type); returns its GUID.

    ``src`` may be a variant itself (an archive exported again): its defaults stay where ``values`` does
    not replace them. :class:`VariantError` when ``src`` declares no defaults resource or a name is not
    one of its parameters.
    """
    src, dest = Path(src), Path(dest)
    with zipfile.ZipFile(src) as zin:
        infos = zin.infolist()
        root = etree.fromstring(zin.read(MODEL_DESCRIPTION))
        if not _declares(root):
            raise VariantError(f"{src.name}: its model description declares no parameter defaults resource "
                               f"(VendorAnnotations tool '{DEFAULTS_TOOL}'): it would not apply the values")
        names = set(zin.namelist())
        try:
            defaults = parse_defaults(zin.read(f"resources/{DEFAULTS_FILE}")) \
                if f"resources/{DEFAULTS_FILE}" in names else {}
        except DefaultsError as err:
            raise VariantError(f"{src.name}: {err}") from None
        defaults.update(values)
        variables = {v.get("name"): v for v in root.iterfind("ModelVariables/ScalarVariable")}
        for name, value in defaults.items():
            var = variables.get(name)
            if var is None or var.get("causality") != "parameter":
                raise VariantError(f"{src.name}: '{name}' is not a parameter of the FMU")
            typed = next(child for child in var if child.tag in _TYPES)
            typed.set("start", _start(value, typed.tag))
        canonical = json.dumps(defaults, sort_keys=True, separators=(",", ":"))
        guid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"urn:sarc-fmi:variant:{root.get('guid')}:{canonical}"))
        root.set("guid", guid)
        md_info = zin.getinfo(MODEL_DESCRIPTION)
        replaced = {MODEL_DESCRIPTION: etree.tostring(root, xml_declaration=True, encoding="UTF-8")}
        if f"resources/{GUID_FILE}" in names:
            replaced[f"resources/{GUID_FILE}"] = (guid + "\n").encode()
        dest.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in infos:
                if info.filename == f"resources/{DEFAULTS_FILE}":
                    continue
                data = replaced.get(info.filename)
                zout.writestr(_member(info.filename, info.date_time, info.external_attr),
                              zin.read(info) if data is None else data, compresslevel=COMPRESS_LEVEL)
            zout.writestr(_member(f"resources/{DEFAULTS_FILE}", md_info.date_time, 0o644 << 16),
                          json.dumps(defaults, indent=1, sort_keys=True) + "\n", compresslevel=COMPRESS_LEVEL)
    return guid

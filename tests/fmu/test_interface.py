"""The core backend's interface of each FMU, taken from its core's Block class, is the one its built model
description declares."""
from __future__ import annotations

import pytest

from fmus.registry import FMUS
from orchestrate.cosim import block_interface, read_interface

#: every attribute of a variable the model descriptions of our FMUs can set, as fmpy reads them
ATTRIBUTES = ("name", "valueReference", "type", "causality", "variability", "initial", "start", "unit", "min",
              "max", "nominal", "description", "declaredType")


@pytest.mark.parametrize("name", list(FMUS))
def test_the_block_class_declares_the_interface_of_the_built_fmu(fmu_dir, name):
    built, declared = read_interface(fmu_dir / f"{name}.fmu"), block_interface(name)
    assert list(declared.variables) == list(built.variables)
    for var in built.variables:
        a, b = built.variables[var], declared.variables[var]
        assert {k: getattr(b, k) for k in ATTRIBUTES} == {k: getattr(a, k) for k in ATTRIBUTES}, var
    assert (declared.model_name, declared.model_identifier) == (built.model_name, built.model_identifier) == (name, name)
    assert (declared.inputs, declared.outputs, declared.input_deps) == (built.inputs, built.outputs, built.input_deps)

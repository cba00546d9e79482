"""The rename of the shipped package (``fmubuild.rename``): the package name and module literals only,
refusals of what is not a package name or not Python, a tag that depends on every path and byte only."""
from __future__ import annotations

import ast

import pytest

from fmubuild.rename import RenameError, package_tag, rename_package


# ---- the rename of the shipped package ---------------------------------------------------------------

_SAMPLE = '''"""Docstring naming fmus.adapter stays as it is."""
import fmus
import fmus.common.contract as block  # a comment on fmus stays
from fmus import KERNELS
from fmus.plant import rk4, model
from fmuslike import fmus as other


def f(obj):
    name = obj.fmus + fmus.KERNELS[0]
    ok = name == "fmus" or name.startswith("fmus.") or name == 'fmus.adapter'
    return ok, "fmus is a package", f"fmus.{name}", b"fmus", "fmusx", other
'''


def test_the_rename_changes_the_package_name_and_module_literals_only():
    out = rename_package(_SAMPLE, "fmus", "fmus_abc")
    tree = ast.parse(out)
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported == {"fmus_abc", "fmus_abc.common.contract"}
    assert {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} == {"fmus_abc", "fmus_abc.plant",
                                                                                    "fmuslike"}
    assert {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} >= {"fmus_abc"}
    assert "fmus" not in {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert "obj.fmus " in out and "import fmus as other" in out  # attributes and imported names: not the package
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, (str, bytes))}
    assert {"fmus_abc", "fmus_abc.", "fmus_abc.adapter"} <= strings
    assert {"fmus is a package", b"fmus", "fmusx", "Docstring naming fmus.adapter stays as it is."} <= strings
    assert "# a comment on fmus stays" in out and 'f"fmus.{name}"' in out
    assert out.count("\n") == _SAMPLE.count("\n")


def test_the_rename_refuses_what_is_not_a_package_name_or_not_python():
    with pytest.raises(RenameError, match="new = 'fmus-1'"):
        rename_package("import fmus\n", "fmus", "fmus-1")
    with pytest.raises(RenameError, match="tokenize"):
        rename_package("x = (\n", "fmus", "fmus_a")


def test_the_tag_depends_on_every_path_and_byte_only():
    files = {"fmus/a.py": b"x = 1\n", "plant_fmu.py": b"import fmus\n"}
    assert package_tag(files) == package_tag(dict(reversed(list(files.items()))))
    assert package_tag(files) != package_tag({**files, "fmus/a.py": b"x = 2\n"})
    assert package_tag(files) != package_tag({"fmus/b.py": b"x = 1\n", "plant_fmu.py": b"import fmus\n"})


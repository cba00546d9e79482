"""Give the package an FMU ships a name of its own (``fmus`` -> ``fmus_<tag>``) by rewriting its sources.

All Python FMUs in a process share one interpreter and one module cache, so two FMUs whose packages had
the same name would share modules: the second would run the first one's code, or look for its own
modules in the first one's (maybe deleted) folder. The build renames each FMU's copy of the package
after a hash of what it ships, so FMUs never share a module unless they ship the same sources.

The rewrite works on tokens and changes two things only: the bare name of the package (``import fmus``,
``from fmus.x import y``, ``fmus.x.f()`` after ``import fmus.x``), never an attribute nor a name imported
from another module that happens to be called ``fmus``; and string literals that are exactly a dotted
module name in the package or such a name's prefix (``"fmus"``, ``"fmus.fmi.slave"``, ``"fmus."``), which
is how code names its own modules (``importlib.import_module`` of a registry entry). Comments, docstrings
and every other byte stay as they are.
"""
from __future__ import annotations

import ast
import hashlib
import io
import keyword
import re
import tokenize
from collections.abc import Mapping

__all__ = ["RenameError", "package_tag", "rename_package"]

#: hex digits of the sources' SHA-256 in the package name: collisions are out of reach at this length
TAG_LENGTH = 12


class RenameError(ValueError):
    """A source cannot be rewritten (it does not tokenize), or a package name is not an identifier."""


def package_tag(files: Mapping[str, bytes]) -> str:
    """A hash of ``files`` (relative path -> content), independent of their order."""
    digest = hashlib.sha256()
    for path in sorted(files):
        for part in (path.encode(), files[path]):
            digest.update(len(part).to_bytes(8, "little"))
            digest.update(part)
    return digest.hexdigest()[:TAG_LENGTH]


def _check_name(name: str, what: str) -> None:
    if not name.isidentifier() or keyword.iskeyword(name):
        raise RenameError(f"{what} = {name!r}: a package name must be a Python identifier")


def _module_literal(token: str, old: str) -> tuple[int, int] | None:
    """Where, in the string token ``token``, the package name to replace sits; None if it names no module."""
    try:
        value = ast.literal_eval(token)
    except (ValueError, SyntaxError):  # f-strings and byte strings name no module
        return None
    if not isinstance(value, str) or not re.fullmatch(rf"{re.escape(old)}(\.\w+)*\.?", value):
        return None
    start = re.match(r"[A-Za-z]*('''|\"\"\"|'|\")", token).end()
    return start, start + len(old)


def rename_package(source: str, old: str, new: str) -> str:
    """``source`` with every reference to the package ``old`` made to ``new`` (see the module docstring)."""
    _check_name(old, "old")
    _check_name(new, "new")
    lines = source.splitlines(keepends=True)
    edits: list[tuple[int, int, int]] = []  # (line index, start column, end column)
    previous = None
    statement_start, from_import, imported_names = True, False, False
    try:
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type == tokenize.NEWLINE:
                statement_start, from_import, imported_names = True, False, False
            elif tok.type == tokenize.NAME and tok.string == "from" and statement_start:
                from_import = True
            elif tok.type == tokenize.NAME and tok.string == "import" and from_import:
                imported_names = True  # after ``from m import``: names of m's attributes, not the package
            significant = tok.type not in (tokenize.NEWLINE, tokenize.NL, tokenize.COMMENT, tokenize.INDENT,
                                           tokenize.DEDENT)
            if significant:
                statement_start = False
            if tok.type == tokenize.NAME and tok.string == old and not imported_names and not (
                    previous is not None and previous.type == tokenize.OP and previous.string == "."):
                edits.append((tok.start[0] - 1, tok.start[1], tok.end[1]))
            elif tok.type == tokenize.STRING and tok.start[0] == tok.end[0]:
                span = _module_literal(tok.string, old)
                if span is not None:
                    edits.append((tok.start[0] - 1, tok.start[1] + span[0], tok.start[1] + span[1]))
            if significant:
                previous = tok
    except (tokenize.TokenError, SyntaxError) as exc:
        raise RenameError(f"source does not tokenize: {exc}") from exc
    for row, start, end in reversed(edits):
        line = lines[row]
        lines[row] = line[:start] + new + line[end:]
    return "".join(lines)

"""The core's C structs as :mod:`ctypes` Structures, generated from their one declaration in
``core.h``.

``core.c`` and :mod:`cbfgen.sim.core` must agree on every member's offset; writing the struct
twice (once in C, once as a ctypes ``_fields_`` list) lets them drift apart silently. So the
header is the only declaration, and this module reads it with a small parser that accepts exactly
the forms the header uses and refuses anything else, naming the line:

* ``typedef struct [tag] { members } name;`` at the top level (besides comments and the
  ``#ifndef``/``#define``/``#endif`` guard and ``#include <...>`` lines);
* members ``[const] base [const] declarator, declarator, ...;`` with ``base`` one of ``int``,
  ``double``, ``uintptr_t`` or ``struct <tag>`` (the latter only through a pointer), and each
  declarator ``name`` or ``*`` (optionally ``* const``) before it.

Arrays, bit-fields, other types (``char``, ``long``, ``unsigned``, ``float``, ``size_t``, …),
unions, nested struct definitions, function pointers and any other preprocessor directive (a
``#pragma pack`` would change the layout) are refused: the parser cannot lay them out as the C
compiler does, so a header using one needs the parser extended and its test run, not a guess.
``tests/sim/test_core_struct.py`` checks the result against gcc's ``sizeof`` and ``offsetof``.
"""
from __future__ import annotations

import ctypes
import re
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Member", "StructDecl", "CoreHeaderError", "parse_structs", "structures", "C_TYPES"]

#: The member base types the parser accepts, and their ctypes. ``uintptr_t`` is ``c_size_t``:
#: ctypes has no ``c_uintptr_t``, and the two have one size and alignment on every platform
#: cbfgen builds on (the layout test checks it on this one).
C_TYPES = {"int": ctypes.c_int, "double": ctypes.c_double, "uintptr_t": ctypes.c_size_t}

_TOKEN = re.compile(r"\s+|(?P<word>[A-Za-z_]\w*)|(?P<punct>[{};,*])|(?P<other>.)", re.S)
_DIRECTIVE = re.compile(r"#\s*(ifndef|define|endif|include)\b(.*)$")


class CoreHeaderError(ValueError):
    """``core.h`` uses a declaration form the parser does not accept (a bug in cbfgen, never the
    user's)."""


@dataclass(frozen=True)
class Member:
    """One member: its name, base type (``int``, ``double``, ``uintptr_t`` or ``struct <tag>``)
    and the number of ``*`` before it."""

    name: str
    base: str
    pointers: int


@dataclass(frozen=True)
class StructDecl:
    """One ``typedef struct [tag] { … } name;``: its typedef name, tag (or None) and members in
    declaration order."""

    name: str
    tag: str | None
    members: tuple[Member, ...]


def _tokens(text: str, source: str) -> list[tuple[str, int]]:
    """The words and punctuation of ``text`` with their line numbers, comments removed and the
    accepted preprocessor lines skipped."""
    # Comments become spaces, keeping the newlines so that line numbers stay right.
    text = re.sub(r"/\*.*?\*/", lambda m: re.sub(r"[^\n]", " ", m.group()), text, flags=re.S)
    text = re.sub(r"//[^\n]*", "", text)
    if "/*" in text:
        raise CoreHeaderError(f"{source}: a comment that is never closed")
    out, guard = [], None
    for number, line in enumerate(text.split("\n"), start=1):
        if line.lstrip().startswith("#"):
            guard = _directive(line.strip(), guard, f"{source}:{number}")
            continue
        for match in _TOKEN.finditer(line):
            if match.group("other") is not None:
                raise CoreHeaderError(f"{source}:{number}: {match.group('other')!r} is not accepted in a "
                                      f"struct declaration here: {line.strip()!r}")
            token = match.group("word") or match.group("punct")
            if token:
                out.append((token, number))
    return out


def _directive(line: str, guard: str | None, where: str) -> str | None:
    """Accept one line of the include guard (``#ifndef G``, ``#define G`` with no value, ``#endif``)
    or ``#include <header>``; returns the guard's name once ``#ifndef`` has given it. Any other
    directive could change the layout (a macro renaming a type, ``#pragma pack``): refused."""
    directive = _DIRECTIVE.match(line)
    kind, rest = (directive.group(1), directive.group(2).strip()) if directive else (None, "")
    if kind == "ifndef" and guard is None and re.fullmatch(r"[A-Za-z_]\w*", rest):
        return rest
    if (kind == "define" and rest == guard) or (kind == "endif" and not rest) or (
            kind == "include" and re.fullmatch(r"<[\w./]+>", rest)):
        return guard
    raise CoreHeaderError(f"{where}: preprocessor line not accepted: {line!r} (only the include guard "
                          "#ifndef G / #define G / #endif and #include <...>)")


class _Reader:
    def __init__(self, tokens: list[tuple[str, int]], source: str):
        self.tokens, self.source, self.i = tokens, source, 0

    def peek(self) -> str | None:
        return self.tokens[self.i][0] if self.i < len(self.tokens) else None

    def fail(self, message: str):
        line = self.tokens[min(self.i, len(self.tokens) - 1)][1] if self.tokens else 1
        raise CoreHeaderError(f"{self.source}:{line}: {message}")

    def take(self, expected: str | None = None) -> str:
        token = self.peek()
        if token is None:
            self.fail(f"the header ends where {expected or 'a token'} was expected")
        if expected is not None and token != expected:
            self.fail(f"expected {expected!r}, found {token!r}")
        self.i += 1
        return token

    def name(self, what: str) -> str:
        token = self.take()
        if not re.fullmatch(r"[A-Za-z_]\w*", token) or token in _KEYWORDS:
            self.i -= 1
            self.fail(f"expected {what}, found {token!r}")
        return token


_KEYWORDS = {"typedef", "struct", "const", "int", "double", "uintptr_t", "union", "enum", "unsigned", "signed",
             "char", "short", "long", "float", "void", "volatile", "static", "extern", "size_t"}


def _skip_const(reader: _Reader) -> None:
    while reader.peek() == "const":
        reader.take()


def _members(reader: _Reader) -> list[Member]:
    members: list[Member] = []
    while reader.peek() != "}":
        _skip_const(reader)
        word = reader.take()
        if word == "struct":
            base = f"struct {reader.name('a struct tag')}"
        elif word in C_TYPES:
            base = word
        else:
            reader.i -= 1
            reader.fail(f"member type {word!r} is not accepted (only {', '.join(C_TYPES)} and struct pointers)")
        _skip_const(reader)
        while True:
            pointers = 0
            while reader.peek() == "*":
                reader.take()
                pointers += 1
                _skip_const(reader)
            if base.startswith("struct ") and not pointers:
                reader.fail(f"a {base} member by value is not accepted (only a pointer to it)")
            members.append(Member(reader.name("a member name"), base, pointers))
            separator = reader.take()
            if separator == ";":
                break
            if separator != ",":
                reader.i -= 1
                reader.fail(f"expected ',' or ';' after member {members[-1].name!r}, found {separator!r} "
                            "(arrays, bit-fields and function pointers are not accepted)")
    reader.take("}")
    return members


def parse_structs(text: str, source: str = "core.h") -> dict[str, StructDecl]:
    """Every ``typedef struct`` of a header, by typedef name, in declaration order.

    Raises
    ------
    CoreHeaderError
        At the first form the parser does not accept (see the module docstring), or for a
        duplicate name, a member name used twice or a ``struct <tag>`` no struct of the header
        declares.
    """
    reader = _Reader(_tokens(text, source), source)
    decls: dict[str, StructDecl] = {}
    while reader.peek() is not None:
        reader.take("typedef")
        reader.take("struct")
        tag = None if reader.peek() == "{" else reader.name("a struct tag")
        reader.take("{")
        members = _members(reader)
        name = reader.name("the typedef name")
        reader.take(";")
        if name in decls:
            reader.fail(f"struct {name} is declared twice")
        seen = [m.name for m in members]
        if len(set(seen)) != len(seen):
            reader.fail(f"struct {name} has a member name twice")
        decls[name] = StructDecl(name, tag, tuple(members))
    tags = {d.tag for d in decls.values() if d.tag}
    for decl in decls.values():
        for m in decl.members:
            if m.base.startswith("struct ") and m.base[len("struct "):] not in tags:
                raise CoreHeaderError(f"{source}: {decl.name}.{m.name} points to {m.base}, which the header "
                                      "does not declare")
    return decls


def structures(header: Path | str) -> dict[str, type[ctypes.Structure]]:
    """The :class:`ctypes.Structure` of every struct of ``header`` (a path), by typedef name,
    its ``_fields_`` in declaration order. A pointer to a struct of the header is a POINTER to
    its Structure, whichever of the two is declared first."""
    path = Path(header)
    decls = parse_structs(path.read_text(), path.name)
    classes = {name: type(name, (ctypes.Structure,), {"__doc__": f"{name} of {path.name}, generated from it."})
               for name in decls}
    by_tag = {d.tag: classes[name] for name, d in decls.items() if d.tag}
    for name, decl in decls.items():
        fields = []
        for m in decl.members:
            ctype = by_tag[m.base[len("struct "):]] if m.base.startswith("struct ") else C_TYPES[m.base]
            for _ in range(m.pointers):
                ctype = ctypes.POINTER(ctype)
            fields.append((m.name, ctype))
        classes[name]._fields_ = fields
    return classes

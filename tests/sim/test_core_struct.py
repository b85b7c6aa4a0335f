"""The core's structs: declared once, in cbfgen/sim/core.h, and the ctypes Structures that
cbfgen/sim/core.py generates from it laid out exactly as the C compiler lays them out (sizeof and
every offsetof, from a C program built with cbfgen's flags), and the parser refusing the forms it
cannot lay out."""
from __future__ import annotations

import ctypes
import os
import subprocess

import pytest

from cbfgen.build import C_FLAGS
from cbfgen.sim import core
from cbfgen.sim.core_struct import CoreHeaderError, parse_structs, structures


def _c_layout(tmp_path, decls) -> dict[str, int]:
    """sizeof of every struct and offsetof of every member, printed by gcc's program."""
    lines = ['#include <stddef.h>', '#include <stdio.h>', '#include "core.h"', "int main(void) {"]
    for name, decl in decls.items():
        lines.append(f'    printf("{name} %lu\\n", (unsigned long)sizeof({name}));')
        for m in decl.members:
            lines.append(f'    printf("{name}.{m.name} %lu\\n", (unsigned long)offsetof({name}, {m.name}));')
    lines += ["    return 0;", "}"]
    (tmp_path / "layout.c").write_text("\n".join(lines) + "\n")
    exe = tmp_path / "layout"
    cc = os.environ.get("CC", "cc")
    built = subprocess.run([cc, *C_FLAGS, "-I", str(core.CORE_HEADER.parent), str(tmp_path / "layout.c"), "-o",
                            str(exe)], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    return {key: int(value) for key, value in (line.split() for line in out.splitlines())}


def test_the_ctypes_structs_have_the_c_compilers_layout(tmp_path):
    decls = parse_structs(core.CORE_HEADER.read_text())
    assert set(decls) == set(core.CORE_STRUCTS) == {"cbf_world", "cbf_idm_job"}
    assert len(decls["cbf_world"].members) == 57 and len(decls["cbf_idm_job"].members) == 12
    c = _c_layout(tmp_path, decls)
    for name, decl in decls.items():
        struct = core.CORE_STRUCTS[name]  # what core.py drives the library with
        assert ctypes.sizeof(struct) == c[name], name
        assert [f for f, _ in struct._fields_] == [m.name for m in decl.members]
        for m in decl.members:
            assert getattr(struct, m.name).offset == c[f"{name}.{m.name}"], f"{name}.{m.name}"
            assert getattr(struct, m.name).size == ctypes.sizeof(dict(struct._fields_)[m.name])


def test_the_member_types_are_the_declared_ones():
    world = {m.name: m for m in parse_structs(core.CORE_HEADER.read_text())["cbf_world"].members}
    assert (world["B"].base, world["B"].pointers) == ("int", 0)
    assert (world["ell"].base, world["ell"].pointers) == ("double", 0)
    assert (world["kind"].base, world["kind"].pointers) == ("int", 1)  # const int *
    assert (world["psi_fn"].base, world["psi_fn"].pointers) == ("uintptr_t", 1)
    assert (world["jobs"].base, world["jobs"].pointers) == ("struct cbf_idm_job", 1)
    fields = dict(core.CORE_STRUCTS["cbf_world"]._fields_)
    assert fields["jobs"]._type_ is core.CORE_STRUCTS["cbf_idm_job"]
    assert fields["kind"]._type_ is ctypes.c_int and fields["v0"]._type_ is ctypes.c_double
    assert fields["ell"] is ctypes.c_double and fields["B"] is ctypes.c_int


def test_core_c_declares_no_struct_of_its_own_and_includes_the_header():
    source = core.CORE_HEADER.with_name("core.c").read_text()
    assert '#include "core.h"' in source
    assert "typedef struct" not in source and "struct {" not in source


def test_the_parser_reads_every_accepted_form(tmp_path):
    header = tmp_path / "h.h"
    header.write_text("""/* a comment, with int x[3]; in it */
#ifndef H_H
#define H_H
#include <stdint.h>
typedef struct {
    const struct b_tag *const b; // a pointer to a struct declared later
    int n, *p, **pp;
    const double *const x, y;
    uintptr_t address;
} a;
typedef struct b_tag {
    double z;
} b;
#endif
""")
    decls = parse_structs(header.read_text())
    assert [(m.name, m.base, m.pointers) for m in decls["a"].members] == [
        ("b", "struct b_tag", 1), ("n", "int", 0), ("p", "int", 1), ("pp", "int", 2), ("x", "double", 1),
        ("y", "double", 0), ("address", "uintptr_t", 0)]
    classes = structures(header)
    assert classes["a"]._fields_[0][1]._type_ is classes["b"]
    assert classes["a"]._fields_[3][1]._type_._type_ is ctypes.c_int


@pytest.mark.parametrize("body, message", [
    ("int x[4];", "'\\[' is not accepted"),
    ("int flag : 1;", "':' is not accepted"),
    ("unsigned n;", "member type 'unsigned'"),
    ("long n;", "member type 'long'"),
    ("char *name;", "member type 'char'"),
    ("float f;", "member type 'float'"),
    ("size_t n;", "member type 'size_t'"),
    ("int (*fn)(double);", "'\\(' is not accepted"),
    ("struct b_tag inner;", "by value is not accepted"),
    ("struct other *p;", "does not declare"),
    ("int n int m;", "expected ',' or ';'"),
    ("int n, n;", "member name twice"),
])
def test_the_parser_refuses_other_member_forms(body, message):
    text = f"typedef struct b_tag {{ double z; }} b;\ntypedef struct {{\n    {body}\n}} a;\n"
    with pytest.raises(CoreHeaderError, match=message):
        parse_structs(text, "bad.h")


@pytest.mark.parametrize("text, message", [
    ("#pragma pack(1)\ntypedef struct { int n; } a;", "preprocessor line not accepted"),
    ("#define int long\ntypedef struct { int n; } a;", "preprocessor line not accepted"),
    ("#if 1\n#endif\n", "preprocessor line not accepted"),
    ("typedef union { int n; } a;", "expected 'struct'"),
    ("int global;", "expected 'typedef'"),
    ("typedef struct { int n; } a;\ntypedef struct { int m; } a;", "declared twice"),
    ("typedef struct { int n; }", "ends where"),
    ("/* never closed\ntypedef struct { int n; } a;", "never closed"),
])
def test_the_parser_refuses_other_header_forms(text, message):
    with pytest.raises(CoreHeaderError, match=message):
        parse_structs(text, "bad.h")


def test_the_refusal_names_the_line():
    with pytest.raises(CoreHeaderError, match=r"bad\.h:3: member type 'long'"):
        parse_structs("typedef struct {\n    int n;\n    long m;\n} a;\n", "bad.h")


def test_the_core_cache_key_covers_the_header(tmp_path, monkeypatch):
    """A change to core.h alone must give a new simcore-<hash> folder (a stale library with the
    old layout must never be loaded)."""
    import shutil

    src, hdr = tmp_path / "core.c", tmp_path / "core.h"
    shutil.copyfile(core.CORE_HEADER.with_name("core.c"), src)
    shutil.copyfile(core.CORE_HEADER, hdr)
    monkeypatch.setattr(core, "_lib", None)
    monkeypatch.setattr(core, "_SOURCE", src)
    monkeypatch.setattr(core, "CORE_HEADER", hdr)
    cache = tmp_path / "cache"
    core.core_library(cache)
    monkeypatch.setattr(core, "_lib", None)
    hdr.write_text(hdr.read_text() + "/* changed */\n")
    core.core_library(cache)
    folders = sorted(p.name for p in cache.iterdir() if p.name.startswith("simcore-"))
    assert len(folders) == 2
    for folder in folders:
        assert (cache / folder / "core.h").exists() and (cache / folder / "libcore.so").exists()

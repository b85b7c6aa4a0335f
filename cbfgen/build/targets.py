"""The generated C on other processors: cross builds, a harness, and what they cost.

A :class:`Target` is a compiler and, where its programs do not run here, an emulator: x86-64
(this machine's ``gcc``), aarch64 and riscv64 Linux (Debian's cross compilers, run under
``qemu-aarch64`` / ``qemu-riscv64``) and a bare-metal Cortex-M4F (``arm-none-eabi-gcc`` with
newlib, run on QEMU's ``mps2-an386`` machine with semihosting). A target whose tools are
missing says which (:meth:`Target.missing`), so a test can skip with the reason.

The harness (``templates/harness/harness.c.j2``) is emitted from a template, like everything
cbfgen writes, with the states it runs rendered into it; one source serves every target. Its
``outputs`` mode prints, per state, the codes, the active set and the bits of A, b, u and the
slack (:func:`read_outputs`), so two targets can be compared exactly (:func:`compare_outputs`);
its ``cost`` mode counts what ``<name>_control`` costs per state (:func:`read_costs`): with
``counter="callgrind"`` under valgrind (one dump per state, :func:`callgrind_counts`), with
``counter="systick"`` on the Cortex-M4F under QEMU with ``-icount shift=0``, where virtual time
advances one nanosecond per guest instruction, so the SysTick's count times
:data:`ICOUNT_INSTRUCTIONS_PER_TICK` is the number of instructions run (deterministic: QEMU's
icount mode is what its record/replay is built on).

The Cortex-M4F build is also measured statically: :func:`section_sizes`, :func:`undefined_symbols`
and :func:`stack_depths` (GCC's ``-fstack-usage`` and ``-fcallgraph-info=su``: every function's
own frame and the deepest chain of frames below it in the generated code).
"""
from __future__ import annotations

import hashlib
import json
import re
import shutil
import struct
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cbfgen.build.shared_library import C_FLAGS
from cbfgen.codegen.render import render_template

__all__ = ["Target", "TARGETS", "CORTEX_M4F_FLAGS", "ICOUNT_INSTRUCTIONS_PER_TICK", "STRICT", "Case",
           "harness_source", "build_harness", "run_harness", "read_outputs", "read_costs", "compare_outputs",
           "callgrind_counts", "compile_object", "section_sizes", "undefined_symbols", "stack_depths",
           "LIBM_FUNCTIONS", "foreign_symbols", "toolchain_versions", "measured_code_digest", "MEASURED_FILE"]

#: The side file of a generated folder that holds what the code was measured to cost on the
#: targets: written by ``bench/bench_targets.py --write``, kept by ``cbfgen compile`` while the C
#: it measured is unchanged (:func:`measured_code_digest`), never compared by ``--check``.
MEASURED_FILE = "targets.json"

#: The flags of a strict build on every target (docs/design.md §5), at -O2.
STRICT = (*C_FLAGS, "-O2")

#: A Cortex-M4F: Thumb-2, the single-precision FPU (FPv4-SP, 16 double registers), hard-float ABI.
CORTEX_M4F_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")

#: QEMU's mps2-an386 clocks the SysTick at 25 MHz; with -icount shift=0 one instruction is one
#: nanosecond of virtual time, so one tick is 40 instructions (checked by the bench on a loop of
#: known length).
ICOUNT_INSTRUCTIONS_PER_TICK = 40

#: libm's functions the generated C can call, in both precisions (what the printers emit).
LIBM_FUNCTIONS = frozenset(
    name + suffix for name in ("sqrt", "hypot", "fabs", "exp", "expm1", "log", "log1p", "pow", "sin", "cos", "tan",
                               "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "fmax", "fmin", "cbrt",
                               "floor", "ceil", "erf", "erfc", "tgamma", "lgamma", "log10", "log2", "exp2")
    for suffix in ("", "f"))


@dataclass(frozen=True)
class Target:
    """A processor the generated C is built for.

    Attributes
    ----------
    name : str
    cc : str
        Its C compiler.
    flags : tuple of str
        Its machine flags (before :data:`STRICT`).
    run : tuple of str
        The command that runs one of its programs (the program's path is appended); empty for
        this machine.
    hosted : bool
        A Linux program (stdout, libc) or a bare-metal one (semihosting, no C library start-up).
    packages : tuple of str
        The Debian packages that provide the compiler and the emulator.
    """

    name: str
    cc: str
    flags: tuple[str, ...] = ()
    run: tuple[str, ...] = ()
    hosted: bool = True
    packages: tuple[str, ...] = ()
    link: tuple[str, ...] = field(default=())
    link_check: str = ""  # a library the compiler must find (libm.a: newlib, or the cross libc)

    def missing(self) -> str | None:
        """Why this target cannot be used here (a tool not found), or None."""
        tools = [self.cc] + ([self.run[0]] if self.run else [])
        absent = [t for t in tools if shutil.which(t) is None]
        if not absent and self.link_check:  # the compiler without its C library (newlib, a cross libc)
            found = subprocess.run([self.cc, *self.flags, f"-print-file-name={self.link_check}"],
                                   capture_output=True, text=True).stdout.strip()
            if not Path(found).is_absolute():
                absent = [f"{self.link_check} of {self.cc}"]
        if absent:
            return (f"{self.name}: {', '.join(absent)} not found (Debian: apt-get install "
                    f"{' '.join(self.packages)}; scripts/setup.sh does it where it can)")
        return None


MPS2 = "mps2-an386"  # QEMU's Arm MPS2 board with the AN386 image: a Cortex-M4 with its FPU

TARGETS: dict[str, Target] = {
    "x86-64": Target("x86-64", "gcc", packages=("gcc",)),
    "aarch64": Target("aarch64", "aarch64-linux-gnu-gcc", run=("qemu-aarch64",), link=("-static",),
                      packages=("gcc-aarch64-linux-gnu", "qemu-user"), link_check="libm.a"),
    "riscv64": Target("riscv64", "riscv64-linux-gnu-gcc", run=("qemu-riscv64",), link=("-static",),
                      packages=("gcc-riscv64-linux-gnu", "qemu-user"), link_check="libm.a"),
    "cortex-m4f": Target("cortex-m4f", "arm-none-eabi-gcc", flags=CORTEX_M4F_FLAGS, hosted=False,
                         run=("qemu-system-arm", "-M", MPS2, "-nographic", "-monitor", "none", "-serial", "none",
                              "-chardev", "stdio,id=semihosting",
                              "-semihosting-config", "enable=on,target=native,chardev=semihosting",
                              "-icount", "shift=0", "-kernel"),
                         packages=("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm"),
                         link_check="libm.a"),
}


@dataclass(frozen=True)
class Case:
    """One state the harness runs: x (NX) and, if not None, the nominal control u_nom (NU)."""

    x: tuple[float, ...]
    u_nom: tuple[float, ...] | None = None


def _literal(value: float, precision: str) -> str:
    """A C99 hexadecimal floating literal: exact, in the build's precision."""
    if precision == "single":
        value = float(np.float32(value))
        return value.hex() + "f" if np.isfinite(value) else "0.0f"
    return float(value).hex()


def harness_source(folder: Path, cases: list[Case], target: Target, mode: str = "outputs", counter: str = "none",
                   repeat: int = 1, stack_probe: bool = False, sources: str = "given states") -> str:
    """The harness of the generated folder's objective with ``cases`` rendered into it.

    Parameters
    ----------
    folder : path
        A folder cbfgen compile wrote (its manifest gives the name, sizes and precision).
    mode : {"outputs", "cost"}
    counter : {"none", "systick", "callgrind"}
        With ``mode="cost"``: what counts each state's calls.
    repeat : int
        Calls of ``<name>_control`` per state in ``cost`` mode (their total is counted).
    stack_probe : bool
        Paint the stack first and print the deepest any call reached (bare metal only).
    """
    manifest = json.loads((Path(folder) / "manifest.json").read_text())
    precision = manifest.get("precision", "double")
    nu, nc = len(manifest["controls"]), len(manifest["constraints"])
    zero = "0.0f" if precision == "single" else "0.0"
    rendered = [{"x": [_literal(v, precision) for v in case.x],
                 "u_nom": [_literal(v, precision) for v in case.u_nom] if case.u_nom is not None else [zero] * nu,
                 "has_nom": int(case.u_nom is not None)} for case in cases]
    bits = 17 if precision == "double" else 9
    line_size = 16 * 6 + 8 * (nc + 2 * nu + 2) + bits * (nc * nu + nc + nu + 1) + 8
    return render_template("harness/harness.c.j2", name=manifest["name"], P=manifest["name"].upper(),
                           precision=precision, target=target.name, cases=rendered, mode=mode, counter=counter,
                           repeat=repeat, stack_probe=stack_probe, semihosting=not target.hosted,
                           line_size=line_size, sources=sources)


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({result.returncode}):\n{result.stderr[-4000:]}")
    return result


def compile_object(target: Target, source: Path, out: Path, *extra: str) -> str:
    """``source`` compiled strictly (:data:`STRICT`) for ``target`` into ``out``; its stderr
    (empty when warning-free; a warning is an error under -Werror anyway)."""
    return _run([target.cc, *target.flags, *STRICT, *extra, "-c", str(source), "-o", str(out)]).stderr


def build_harness(target: Target, folder: Path, cases: list[Case], work: Path, mode: str = "outputs",
                  counter: str = "none", repeat: int = 1, stack_probe: bool = False, stack_bytes: int = 65536,
                  sources: str = "given states", extra: tuple[str, ...] = (), objective: Path | None = None) -> Path:
    """Render the harness into ``work`` and build it with ``folder``'s objective for ``target``
    (strict flags; bare metal: the start-up and linker script of templates/harness, newlib's
    libm, a link map ``harness.map``). ``objective``: the objective already compiled for the
    target (:func:`compile_object`), linked instead of compiling its .c again. Returns the
    program's path."""
    folder, work = Path(folder), Path(work)
    work.mkdir(parents=True, exist_ok=True)
    name = json.loads((folder / "manifest.json").read_text())["name"]
    (work / "harness.c").write_text(harness_source(folder, cases, target, mode, counter, repeat, stack_probe, sources))
    exe = work / ("harness.elf" if not target.hosted else "harness")
    sources_ = [str(work / "harness.c"), str(objective if objective is not None else folder / f"{name}.c")]
    cmd = [target.cc, *target.flags, *STRICT, *extra, "-I", str(folder)]
    if target.hosted:
        cmd += [*sources_, *target.link, "-lm", "-o", str(exe)]
        _run(cmd)
        return exe
    return build_bare_metal(target, sources_, work, tuple(cmd[1:]), stack_bytes)


def build_bare_metal(target: Target, sources: list, work: Path, flags: tuple[str, ...] | None = None,
                     stack_bytes: int = 65536) -> Path:
    """``sources`` linked for a bare-metal ``target`` with the start-up and linker script of
    templates/harness (semihosting's ``void harness_write(const char *)`` for output, ``main``'s
    return value as the exit code), newlib's libm and libgcc, and a link map ``harness.map``;
    ``flags``: the compiler's flags (default: the target's and :data:`STRICT`). Returns
    ``work/harness.elf``."""
    work = Path(work)
    context = {"machine": MPS2, "stack_bytes": stack_bytes}
    (work / "startup.c").write_text(render_template("harness/cortex_m_startup.c.j2", **context))
    (work / "harness.ld").write_text(render_template("harness/cortex_m.ld.j2", **context))
    exe = work / "harness.elf"
    _run([target.cc, *(flags if flags is not None else (*target.flags, *STRICT)), *map(str, sources),
          str(work / "startup.c"), "-nostartfiles", "-T", str(work / "harness.ld"), f"-Wl,-Map={work / 'harness.map'}",
          "-lm", "-lc", "-lgcc", "-o", str(exe)])
    return exe


def run_harness(target: Target, exe: Path, timeout: float = 600.0, prefix: tuple[str, ...] = ()) -> str:
    """Run a harness on its target (under its emulator); its output. ``prefix`` goes before
    the command (valgrind, for instance)."""
    return _run([*prefix, *target.run, str(exe)], timeout=timeout).stdout


def _real(word: str, precision: str) -> float:
    if precision == "single":
        return struct.unpack("<f", struct.pack("<I", int(word, 16)))[0]
    return struct.unpack("<d", struct.pack("<Q", int(word, 16)))[0]


def read_outputs(text: str, precision: str, nc: int, nu: int) -> list[dict]:
    """The harness's ``outputs`` lines: per state its ``setup`` and ``code``, ``iterations``,
    ``active``, ``A`` (NC × NU), ``b``, ``u`` and ``slack`` (reals decoded from their bits)."""
    rows = []
    for line in text.splitlines():
        if not line or not line[0].isdigit():
            continue
        words = line.split()
        k, setup, code, iterations, n_active = (int(w) for w in words[:5])
        active = [int(w) for w in words[5:5 + n_active]]
        reals = [_real(w, precision) for w in words[5 + n_active:]]
        assert len(reals) == nc * nu + nc + nu + 1, line
        rows.append({"k": k, "setup": setup, "code": code, "iterations": iterations, "active": active,
                     "A": np.array(reals[:nc * nu]).reshape(nc, nu), "b": np.array(reals[nc * nu:nc * nu + nc]),
                     "u": np.array(reals[nc * nu + nc:nc * nu + nc + nu]), "slack": reals[-1]})
    return rows


def read_costs(text: str) -> tuple[list[dict], int | None]:
    """The harness's ``cost`` lines (per state: ``code``, ``iterations``, ``count``) and the
    stack depth it printed (None without the probe)."""
    rows, stack = [], None
    for line in text.splitlines():
        words = line.split()
        if words[:1] == ["stack"]:
            stack = int(words[1])
        elif words and words[0].isdigit():
            k, code, iterations, count = (int(w) for w in words[:4])
            rows.append({"k": k, "code": code, "iterations": iterations, "count": count})
    return rows, stack


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    """The largest |a - b| / max(|a|, |b|, 1) over the entries (0 where both are equal): relative
    for entries of magnitude 1 or more, absolute below (u and the slack are O(1) quantities whose
    exact zeros may come out as 1e-17 on another target)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), 1.0)
    diff = np.where(same, 0.0, np.abs(a - b) / scale)
    return float(np.nanmax(np.where(np.isnan(diff), np.inf, diff))) if diff.size else 0.0


def compare_outputs(mine: list[dict], reference: list[dict]) -> dict:
    """How far two targets' outputs are apart: the largest relative difference of A and b over
    every state, of u and the slack over the states whose codes are the same; the states whose
    codes differ (``different_code``), and those whose codes are the same but whose iteration
    counts or active sets are not (``different_path``)."""
    assert [r["k"] for r in mine] == [r["k"] for r in reference]
    worst = {"A": 0.0, "b": 0.0, "u": 0.0, "slack": 0.0}
    different, codes = [], []
    for m, r in zip(mine, reference):
        if (m["setup"], m["code"]) != (r["setup"], r["code"]):
            codes.append(m["k"])
        elif (m["iterations"], m["active"]) != (r["iterations"], r["active"]):
            different.append(m["k"])
        for key in ("A", "b") if m["code"] != r["code"] else worst:
            worst[key] = max(worst[key], _relative(m[key], r[key]))
    return {"max_relative": worst, "states": len(mine), "different_path": different, "different_code": codes}


def callgrind_counts(folder: Path) -> list[int]:
    """The instructions (Ir) of every dump of a callgrind run in ``folder`` (run with
    ``--collect-atstart=no``), in dump order: one per state of a ``counter="callgrind"`` harness."""
    counts = []
    # callgrind.out.<pid>.<n>: the n-th dump (CALLGRIND_DUMP_STATS); callgrind.out.<pid> is the one
    # at exit, after the last state, which holds nothing
    numbered = [(int(m[1]), p) for p in Path(folder).glob("callgrind.out.*")
                if (m := re.fullmatch(r"callgrind\.out\.\d+\.(\d+)", p.name))]
    for _, dump in sorted(numbered):
        for line in dump.read_text().splitlines():
            if line.startswith(("summary:", "totals:")):
                counts.append(int(line.split()[1]))
                break
    return counts


# -- the bare-metal build, measured -------------------------------------------------------------------

def section_sizes(target: Target, obj: Path) -> dict[str, int]:
    """The sizes in bytes of an object's (or program's) sections (``<prefix>size -A``)."""
    size = target.cc.replace("gcc", "size")
    sizes = {}
    for line in _run([size, "-A", str(obj)]).stdout.splitlines():
        words = line.split()
        if len(words) >= 2 and words[0].startswith(".") and words[1].isdigit():
            sizes[words[0]] = sizes.get(words[0], 0) + int(words[1])
    return sizes


def undefined_symbols(target: Target, obj: Path) -> list[str]:
    """The symbols an object needs from elsewhere (``<prefix>nm -u``)."""
    nm = target.cc.replace("gcc", "nm")
    return sorted({line.split()[-1] for line in _run([nm, "-u", str(obj)]).stdout.splitlines() if line.strip()})


def foreign_symbols(symbols: list[str]) -> dict[str, list[str]]:
    """The undefined symbols by where they come from: ``libm``; ``libgcc`` (the compiler's
    runtime: ``__aeabi_*``, the software double arithmetic on a core without a double FPU);
    ``memory`` (memset and memcpy, which GCC emits for array initialisation and requires of every
    freestanding environment); and ``other``, which must be empty."""
    groups: dict[str, list[str]] = {"libm": [], "libgcc": [], "memory": [], "other": []}
    for s in symbols:
        if s in LIBM_FUNCTIONS:
            groups["libm"].append(s)
        elif s.startswith("__aeabi_") or s.startswith("__") and s.endswith(("df3", "sf3", "si2", "di2")):
            groups["libgcc"].append(s)
        elif s in ("memset", "memcpy", "memmove", "memcmp"):
            groups["memory"].append(s)
        else:
            groups["other"].append(s)
    return groups


_NODE = re.compile(r'node: \{ title: "(?P<title>[^"]+)" label: "(?P<label>[^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "(?P<source>[^"]+)" targetname: "(?P<target>[^"]+)"')


def stack_depths(ci_file: Path) -> dict[str, dict]:
    """Every function of a translation unit compiled with ``-fcallgraph-info=su``: its own
    frame (``self``, bytes, GCC's ``-fstack-usage``), the deepest chain of frames through the
    functions of the unit it calls (``depth``, its own included) and the functions outside the
    unit it calls (``external``: libm, libgcc, memset; their frames are not in the figure)."""
    text = Path(ci_file).read_text()
    own, names = {}, {}
    for m in _NODE.finditer(text):
        title, label = m["title"], m["label"]
        names[title] = label.split("\\n")[0]
        frame = re.search(r"\\n(\d+) bytes \(([^)]*)\)", label)
        if frame:
            own[title] = (int(frame[1]), frame[2])
    calls: dict[str, set[str]] = {}
    for m in _EDGE.finditer(text):
        calls.setdefault(m["source"], set()).add(m["target"])

    def depth(title: str, seen: tuple = ()) -> int:
        if title in seen:
            raise ValueError(f"recursion through {names[title]}: no static stack bound")
        return own[title][0] + max((depth(t, seen + (title,)) for t in calls.get(title, ()) if t in own), default=0)

    result = {}
    for title, (size, kind) in own.items():
        reach, stack = set(), [title]
        while stack:  # every function reachable from this one, for its external calls
            for t in calls.get(stack.pop(), ()):
                if t not in reach:
                    reach.add(t)
                    stack.append(t)
        result[names[title]] = {"self": size, "kind": kind, "depth": depth(title),
                                "external": sorted(names.get(t, t) for t in reach if t not in own)}
    return result


def measured_code_digest(files: dict[str, str], name: str) -> dict[str, str]:
    """The SHA-256 of the generated ``<name>.c`` and ``<name>.h`` as the compiler sees them:
    without their comments (a reworded comment measures the same) and the header without its
    objective-hash line (which changes with any template, also those of the Python module)."""
    def code(text: str) -> str:
        return _COMMENT.sub(" ", text)

    header = "".join(line for line in files[f"{name}.h"].splitlines(keepends=True) if "_OBJECTIVE_HASH" not in line)
    return {f"{name}.c (without comments)": hashlib.sha256(code(files[f"{name}.c"]).encode()).hexdigest(),
            f"{name}.h (without comments and its hash line)": hashlib.sha256(code(header).encode()).hexdigest()}


#: A C comment of the generated code (which has no "/*" inside a string literal).
_COMMENT = re.compile(r"/\*.*?\*/", re.S)


def toolchain_versions(targets: list[Target]) -> dict[str, str]:
    """The first line of ``--version`` of every compiler and emulator the targets use."""
    versions = {}
    for target in targets:
        for tool in (target.cc, *(target.run[:1])):
            if shutil.which(tool):
                versions[tool] = _run([tool, "--version"]).stdout.splitlines()[0].strip()
    return versions

"""Building generated C as an embedder does: strict flags, sanitizers, small host programs.

``run`` runs a command and fails with its stderr; ``program`` builds a host ``main.c`` against a
generated folder's ``<name>.c``. The host programs that several test modules build are here too:
the adversarial-state harness of ``<name>_control`` (``ADVERSARIAL_HARNESS``, written for m1) and
the exact-workspace check of ``<name>_control_work`` (``WORKSPACE``, written for m3), and the check
that the ctypes binding equals the C layout (``check_ctypes_bindings``).
"""
from __future__ import annotations

import ctypes
import re
import subprocess
from pathlib import Path

from cbfgen.build import C_FLAGS, CompiledObjective, info_structure

SANITIZED = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1")


def run(cmd, **kw) -> subprocess.CompletedProcess:
    """Run ``cmd`` (text, output captured); a non-zero exit fails the test with its stderr."""
    result = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert result.returncode == 0, f"{' '.join(map(str, cmd))}:\n{result.stderr}"
    return result


def program(tmp_path, folder, name, source, *flags) -> Path:
    """Build tmp_path/main.c (``source``) with folder/<name>.c strictly; the executable's path."""
    (tmp_path / "main.c").write_text(source)
    exe = tmp_path / "main"
    run(["gcc", *C_FLAGS, *flags, "-I", str(folder), str(tmp_path / "main.c"), str(folder / f"{name}.c"),
         "-lm", "-o", str(exe)])
    return exe


#: Random and adversarial states (NaN, ±inf, ±1e300, 1e-300) through m1_control: it prints the count
#: of each status code (-4..3) and fails on an unknown code or a non-finite u with a status ≥ 0.
ADVERSARIAL_HARNESS = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "m1.h"
/* Random and adversarial states through m1_control: every call must return a status code. */
int main(void) {
    double x[M1_NX], u[M1_NU], nominal[M1_NU] = {0.5, -1.0};
    const double bad[] = {NAN, INFINITY, -INFINITY, 1e300, -1e300, 1e-300, 0.0};
    m1_info info;
    int k, i, code, counts[8] = {0};
    srand(7);
    for (k = 0; k < 20000; ++k) {
        for (i = 0; i < M1_NX; ++i) {
            x[i] = (rand() / (double)RAND_MAX - 0.5) * 200.0;
        }
        if (k % 3 == 0) {
            x[rand() % M1_NX] = bad[rand() % 7];
        }
        code = m1_control(x, NULL, (k % 2) ? nominal : NULL, u, (k % 5) ? &info : NULL);
        if (code < -4 || code > 2) {
            printf("unexpected status %d\n", code);
            return 1;
        }
        counts[code + 4] += 1;
        if (code >= 0 && (!isfinite(u[0]) || !isfinite(u[1]))) {
            printf("non-finite u with status %d\n", code);
            return 1;
        }
    }
    if (m1_control(NULL, NULL, NULL, u, &info) != M1_ERR_NULL
        || m1_control(x, NULL, NULL, NULL, &info) != M1_ERR_NULL) {
        return 1;
    }
    for (i = 0; i < 8; ++i) {
        printf("%d ", counts[i]);
    }
    printf("\n");
    return 0;
}
"""

#: <name>_control_work in heap buffers of exactly WORK_DOUBLES and WORK_INTS filled with garbage
#: against <name>_control, on states read from stdin: prints "count same solved relaxed fallback".
WORKSPACE = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "m3.h"
int main(void) {
    double x[M3_NX] = {0}, u[M3_NU], u_work[M3_NU];
    double *work = malloc(sizeof(double) * M3_WORK_DOUBLES); /* exactly the stated size */
    int *iwork = malloc(sizeof(int) * M3_WORK_INTS);
    m3_info info, info_work;
    int i, k, same = 0, count = 0, seen[3] = {0, 0, 0};
    if (m3_control_work(x, NULL, NULL, u, &info, NULL, iwork) != M3_ERR_NULL) return 2;
    if (m3_control_work(x, NULL, NULL, u, &info, work, NULL) != M3_ERR_NULL) return 3;
    while (1) {
        for (i = 0; i < M3_NX; ++i) {
            if (scanf("%lf", &x[i]) != 1) {
                printf("%d %d %d %d %d\n", count, same, seen[0], seen[1], seen[2]);
                free(work);
                free(iwork);
                return 0;
            }
        }
        for (i = 0; i < M3_WORK_DOUBLES; ++i) work[i] = NAN; /* garbage the solver must not read */
        for (i = 0; i < M3_WORK_INTS; ++i) iwork[i] = -12345;
        memset(&info, 0, sizeof info);
        memset(&info_work, 0, sizeof info_work);
        k = m3_control(x, NULL, NULL, u, &info);
        if (k != m3_control_work(x, NULL, NULL, u_work, &info_work, work, iwork)) continue;
        count += 1;
        if (k >= 0 && k <= 2) seen[k] += 1;
        same += memcmp(u, u_work, sizeof u) == 0 && info.iterations == info_work.iterations
            && info.n_active == info_work.n_active
            && memcmp(info.active, info_work.active, sizeof(int) * info.n_active) == 0
            && (info.max_slack == info_work.max_slack || (k == M3_FALLBACK));
    }
}
"""


def check_ctypes_bindings(name: str, folder: Path, tmp_path: Path) -> None:
    """The ctypes binding of the C build of ``folder`` (cbfgen.build.shared_library) equals what the C
    compiler lays out: every field of <name>_info (offset and size), the struct's size, the
    workspace sizes, and every function the header declares, with its arity."""
    c = CompiledObjective(folder, "c")
    abi = c.abi
    P = name.upper()
    lines = [f'printf("%zu %zu\\n", offsetof({name}_info, {f.name}), sizeof(((({name}_info *)0)->{f.name})));'
             for f in abi.info]
    source = (f'#include <stddef.h>\n#include <stdio.h>\n#include "{name}.h"\nint main(void) {{\n'
              + "\n".join(lines) + f'\nprintf("%zu %d %d\\n", sizeof({name}_info), {P}_WORK_DOUBLES, {P}_WORK_INTS);\n'
              "return 0;\n}\n")
    exe = program(tmp_path, folder, name, source)
    rows = [tuple(int(v) for v in line.split()) for line in run([str(exe)]).stdout.splitlines()]
    Info = info_structure(abi)
    assert rows[:-1] == [(getattr(Info, f.name).offset, getattr(Info, f.name).size) for f in abi.info]
    assert rows[-1] == (ctypes.sizeof(Info), abi.work_size("double"), abi.work_size("int"))
    assert c._Info is not None and ctypes.sizeof(c._Info) == rows[-1][0]
    # Every function the header declares is one of the ABI's, bound by cbfgen.build.shared_library with its arity.
    header = (folder / f"{name}.h").read_text()
    declared = re.findall(rf"^int {name}_(\w+)\(([^;]*)\);", header, re.M | re.S)
    assert sorted(short for short, _ in declared) == sorted(f.short for f in abi.functions)
    for short, args in declared:
        bound = getattr(c._lib, f"{name}_{short}")
        assert bound.restype is ctypes.c_int and len(bound.argtypes) == len(args.split(","))

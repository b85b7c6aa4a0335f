"""The compile cache (cbfgen/build/cache.py, issue 11): a damaged entry -- another objective's
library, a truncated library or module, garbage, a manifest that is not JSON, no checksums, what
killed writers leave -- is rebuilt, never loaded, and the rebuilt entry gives the A and b of the
committed generated code."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from support.crash import cache_is_sound, dead_pid, env, leftover_name
from support.paths import GENERATED, REPO
from support.states import random_states

_LOAD = """
import json, sys
import numpy as np
from cbfgen.build import compile_objective
from cbfgen.authoring.loader import load_objective_file
cache, states = sys.argv[1], json.loads(sys.argv[2])
out = {}
for name in states:
    (objective,) = load_objective_file(f"objectives/{name}.py").objectives
    c = compile_objective(objective, backend="c", cache_dir=cache)
    A, b = c.qp_setup_batch(np.array(states[name]))
    out[name] = {"A": A.tolist(), "b": b.tolist(), "folder": str(c.folder)}
print(json.dumps(out))
"""


def _golden(name: str, X: np.ndarray):
    """A and b from the committed generated/<name>/<name>.py (independent of any cache)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"golden_{name}", GENERATED / name / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.qp_setup_batch(X)


def test_a_damaged_cache_entry_is_rebuilt_and_loads_right(tmp_path):
    rng = np.random.default_rng(20261113)
    names = ["s1", "m1"]
    states = {n: random_states(json.loads((GENERATED / n / "manifest.json").read_text()), 20, rng) for n in names}
    cache = tmp_path / "cache"

    def load() -> dict:
        run = subprocess.run([sys.executable, "-c", _LOAD, str(cache), json.dumps({n: X.tolist() for n, X in
                                                                                    states.items()})],
                             cwd=REPO, env=env(cache), capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        result = json.loads(run.stdout)
        for name in names:
            A, b = _golden(name, states[name])
            np.testing.assert_allclose(result[name]["A"], A, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(result[name]["b"], b, rtol=1e-12, atol=1e-9)
        return {n: Path(result[n]["folder"]) for n in names}

    folders = load()
    s1, m1 = folders["s1"], folders["m1"]
    damages = [
        # another objective's library (it loads, without m1's functions); a truncated library; a
        # truncated module and no checksums (an entry of before); what killed writers leave
        lambda: (shutil.copyfile(s1 / "libs1.so", m1 / "libm1.so"),
                 (s1 / "libs1.so").write_bytes((s1 / "libs1.so").read_bytes()[:300]),
                 (s1 / "s1.py").write_text((s1 / "s1.py").read_text()[:500]), (s1 / "checksums.json").unlink(),
                 leftover_name(m1, "tmp", dead_pid()).mkdir()),
        # garbage for a library and a manifest that is not JSON; a half-written C file whose library
        # is not built yet, and a killed build's temporary library
        lambda: ((s1 / "libs1.so").write_bytes(os.urandom(4096)), (s1 / "manifest.json").write_text("{"),
                 (m1 / "libm1.so").unlink(), (m1 / "m1.c").write_text((m1 / "m1.c").read_text()[:2000]),
                 leftover_name(m1 / "libm1.so", "tmp", dead_pid()).write_bytes(b"\x7fELF")),
    ]
    for damage in damages:
        damage()
        assert load() == folders
        cache_is_sound(cache)
    assert sorted(os.listdir(cache)) == sorted(f.name for f in folders.values())
    assert not [p for p in m1.iterdir() if p.name.startswith(".")]

"""Call the generated Python module directly: it needs only numpy, not cbfgen.

    python examples/call_python.py generated/m1
"""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

folder = Path(sys.argv[1] if len(sys.argv) > 1 else "generated/m1")
name = json.loads((folder / "manifest.json").read_text())["name"]
spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)

# x follows manifest["state"]: p, v, a of every car, in declaration order.
state = {"p_R1": 0.0, "v_R1": 30.0, "a_R1": 0.0, "p_H1": -30.0, "v_H1": 30.0, "a_H1": 0.0,
         "p_R2": -5.0, "v_R2": 30.0, "a_R2": 0.0, "p_H2": -35.0, "v_H2": 30.0, "a_H2": 0.0}
x = np.array([state[n] for n in module.STATE])
A, b = module.qp_setup(x)  # theta=None: the defaults
print("constraints:", module.CONSTRAINTS, "controls:", module.CONTROLS)
print("A =", A.tolist())
print("b =", b.tolist())
print("psi =", module.psi(x).tolist())

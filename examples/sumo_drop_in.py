"""Drop a cbfgen controller into your own SUMO loop — no cbfgen simulator involved.

    cbfgen simulate objectives/s1.py --engine sumo --out out/s1        # writes out/s1/sumo/run.sumocfg
    python examples/sumo_drop_in.py objectives/s1.py out/s1/sumo/run.sumocfg

Any SUMO configuration works whose vehicles include the objective's cars under the same ids
(here the one cbfgen wrote). Every step this loop reads p, v and the measured a of the
objective's cars over TraCI, calls the generated C controller (``CompiledObjective.control``:
A(x), b(x) and the QP in C, a few hundred ns), and sends the robots' u with
``setAcceleration``. Positions along the lane can be SUMO's own: the objective only uses their
differences. The objective is compiled for the topology it declares, so this loop suits
single-lane objectives (for lane changes, ``cbfgen simulate --engine sumo`` switches the
derivation when the leaders change).
"""
from __future__ import annotations

import sys

import libsumo as traci

import cbfgen
from cbfgen.authoring.loader import load_objective_file


def main(objective_file: str, sumocfg: str, seconds: float = 30.0) -> float | None:
    """Run the loop; return the first time (s) at which every ψ ≥ 0, or None."""
    (scenario,) = load_objective_file(objective_file).scenarios
    compiled = cbfgen.compile(scenario.build(), backend="c")
    state = compiled.manifest["state"]  # "p_R1", "v_R1", "a_R1", ... in the generated code's order
    cars = [name[2:] for name in state[::3]]
    robots = compiled.manifest["controls"]  # "u_R1", ...
    traci.start(["sumo", "-c", sumocfg, "--no-step-log", "true", "--no-warnings", "true"])
    try:
        traci.simulationStep()  # the cars enter
        start = traci.simulation.getTime()
        for control in robots:
            traci.vehicle.setSpeedMode(control[2:], 0)  # the command is the acceleration, unchecked
            traci.vehicle.setLaneChangeMode(control[2:], 0)
        dt = traci.simulation.getDeltaT()
        met_at = None
        for _ in range(int(round(seconds / dt))):
            x = [value for car in cars for value in (traci.vehicle.getLanePosition(car), traci.vehicle.getSpeed(car),
                                                     traci.vehicle.getAcceleration(car))]
            if met_at is None and (compiled.psi(x) >= 0).all():
                met_at = traci.simulation.getTime() - start
            u, status, _ = compiled.control(x)  # status 1: the relaxed QP; 2: fallback
            for control, value in zip(robots, u):
                traci.vehicle.setAcceleration(control[2:], float(value), dt)
            traci.simulationStep()
        return met_at
    finally:
        traci.close()


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    met = main(sys.argv[1], sys.argv[2])
    print("objective met at", "never" if met is None else f"{met:.2f} s")

"""The CBF as an action filter: a cruise-control policy on M1, with and without the filter.

The policy is proportional: each robot accelerates toward 30 m/s, u = k (30 − v). It knows
nothing of the merge. Through ``cbfgen/Influence-v0`` (cbfgen.gym) the M1 objective's CBF QP
changes that action as little as it can (J = ‖u − action‖²) so that ψ_front and ψ_back rise to
0, and H2 merges between R1 and H1; without the filter (``filter=False``) the robots cruise, the
gap H2 needs never opens and ψ_back stays at −15 m. Nothing is trained::

    python examples/gym_filter.py --horizon 6 --out /tmp/out/gym_filter

writes ``psi.png`` (ψ of both runs against time) into the folder and prints what each run did.
Needs the gym extra (``pip install 'cbfgen[gym]'``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium
import matplotlib
import numpy as np

import cbfgen.gym  # noqa: F401  (registers cbfgen/Influence-v0)

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

OBJECTIVE = Path(__file__).resolve().parent.parent / "objectives" / "m1.py"


def cruise(x: np.ndarray, speeds: list[int], gain: float = 0.5, v_ref: float = 30.0) -> np.ndarray:
    """The proportional policy: u = gain (v_ref − v) for each robot (speeds: their v in x)."""
    return gain * (v_ref - x[speeds])


def episode(filter: bool, horizon_s: float, qp: str) -> dict:
    """One episode of the cruise policy; ψ, the correction and the lane changes of every step."""
    env = gymnasium.make("cbfgen/Influence-v0", objective=str(OBJECTIVE), horizon_s=horizon_s, filter=filter, qp=qp)
    x, info = env.reset(seed=0)
    names = info["state_names"]
    speeds = [names.index("v_" + c[2:]) for c in info["control_names"]]  # u_R1 -> v_R1
    t, psi, correction, changes = [0.0], [info["psi"]], [], []
    done = False
    while not done:
        x, reward, terminated, truncated, info = env.step(cruise(x, speeds))
        done = terminated or truncated
        t.append(info["t"])
        psi.append(info["psi"])
        correction.append(info["correction"])
        changes += [(info["t"], c["car"], c["from"], c["to"]) for c in info["lane_changes"]]
    env.close()
    return {"t": np.array(t), "psi": np.array(psi), "correction": np.array(correction), "changes": changes,
            "collided": terminated, "names": env.unwrapped.constraint_names}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder for psi.png")
    parser.add_argument("--horizon", type=float, default=10.0, help="simulated seconds (default 10)")
    parser.add_argument("--qp", choices=("c", "clarabel"), default="c", help="who solves the filter's QP")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {"filter": episode(True, args.horizon, args.qp), "no filter": episode(False, args.horizon, args.qp)}
    fig, axes = plt.subplots(1, len(runs["filter"]["names"]), figsize=(10, 3.5), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, runs["filter"]["names"])):
        for label, run in runs.items():
            ax.plot(run["t"], run["psi"][:, i], label=label)
        ax.axhline(0.0, color="k", ls="--", lw=0.8)
        ax.set(title=f"ψ_{name}", xlabel="t (s)", ylabel="m")
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "psi.png", dpi=120)
    for label, run in runs.items():
        final = ", ".join(f"ψ_{n} = {v:.2f}" for n, v in zip(run["names"], run["psi"][-1]))
        changes = "; ".join(f"{car} {a}->{b} at {t:.2f} s" for t, car, a, b in run["changes"]) or "none"
        print(f"{label}: {final}; mean correction {run['correction'].mean():.3f} m/s²; lane changes: {changes}"
              f"{'; COLLISION' if run['collided'] else ''}")
    print(f"-> {out / 'psi.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Choose the settings of issue 12's noise designs on development seeds (never seed 0).

Candidates, the seeds and the rule are fixed here before the run: each candidate of
``CANDIDATES`` runs the aggressive study (safe protocol, Δt = 0.1 s, nominal model) with
``PAIRS`` pairs at seed ``SEED`` and σ_a = 0.1 and 0.2; for each design the candidate with the
smallest mean paired difference in H1's intended mean |jerk|, averaged over the two σ_a, wins
(an effect size, not a p-value). The winners go into ``cbfgen/studies/aggressive/designs.py`` by hand; the
output of this script is quoted in docs/studies-aggressive.md.

    PYTHONPATH=. python scripts/select_noise_designs.py [--jobs 2]
"""
from __future__ import annotations

import argparse
import time

from cbfgen.studies.aggressive.designs import NoiseDesign
from cbfgen.studies.aggressive.estimators import EstimatorSpec
from cbfgen.studies.aggressive.sweep import Cell, run_sweep

SEED, PAIRS, SIGMAS = 1000, 60, (0.1, 0.2)
CANDIDATES = {
    "measured": [NoiseDesign("measured", "")],
    "est_model": [NoiseDesign("est_model", "", EstimatorSpec("model"))],
    "est_ema": [NoiseDesign(f"est_ema_a{a:g}", "", EstimatorSpec("ema", alpha=a)) for a in (0.1, 0.3, 0.6)],
    "est_kalman": [NoiseDesign(f"est_kalman_q{q:g}", "", EstimatorSpec("kalman", q=q)) for q in (0.3, 1.0, 3.0)],
    "robust_margin": [NoiseDesign(f"robust_margin_{m:g}", "", margin_s2=m) for m in (10.0, 25.0, 50.0)],
    # the jerk-aware cost w·(ḟ_H1)², a grid over two decades fixed before its run
    "jerk_cost": [NoiseDesign(f"jerk_cost_w{w:g}", "", jerk_weight=w) for w in (0.3, 1.0, 3.0, 10.0)],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--only", nargs="*", choices=sorted(CANDIDATES), help="these designs' candidates only")
    args = parser.parse_args()
    chosen = {k: v for k, v in CANDIDATES.items() if not args.only or k in args.only}
    cells = [Cell("design", s, 1.0, "nominal", d) for group in chosen.values() for d in group for s in SIGMAS]
    started = time.perf_counter()
    rows = run_sweep(cells, PAIRS, SEED, jobs=args.jobs)
    print(f"{len(cells)} cells, {PAIRS} pairs each at seed {SEED}: {time.perf_counter() - started:.0f} s")
    by_name = {}
    for row in rows:
        c = row["stats"]["intended"]
        by_name.setdefault(row["cell"].design_name, []).append(c["diff"])
        print(f"{row['cell'].design_name:20s} sigma={row['cell'].accel_sd:<4g} intended diff {c['diff']:+.4f} "
              f"[{c['ci_low']:+.4f}, {c['ci_high']:+.4f}] t={c['t']:.2f}  relaxed {row['stats']['relaxed_steps']} "
              f"collisions {row['stats']['collisions_influence']}")
        a, st = row["stats"]["applied"], row["stats"]
        print(f"{'':20s} applied diff {a['diff']:+.4f} [{a['ci_low']:+.4f}, {a['ci_high']:+.4f}] t={a['t']:.2f}  "
              f"floor {st['floor_intended_influence']:.4f} / {st['floor_intended_control']:.4f}  "
              f"H1 {st['speed_influence']:.1f} / {st['speed_control']:.1f} m/s, gap {st['gap_influence']:.1f} / "
              f"{st['gap_control']:.1f} m")
    for design, group in chosen.items():
        best = min(group, key=lambda d: sum(by_name[d.name]) / len(by_name[d.name]))
        print(f"chosen for {design}: {best.name} (mean diff {sum(by_name[best.name]) / 2:+.4f})")


if __name__ == "__main__":
    main()

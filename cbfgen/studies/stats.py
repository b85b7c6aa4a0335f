"""Paired comparisons: the dependent-samples t-test of the paper, with what it leaves out.

``scipy.stats.ttest_rel`` does the test; this adds the mean difference with its 95% confidence
interval and the effect size d_z = mean(d) / sd(d), so that a result is reported with its size,
not only its p-value.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["PairedTest", "paired_test"]


@dataclass(frozen=True)
class PairedTest:
    """A paired comparison of a (e.g. with influence) against b (the same trials without)."""

    n: int
    mean_a: float
    mean_b: float
    mean_diff: float  # mean of a − b
    ci95: tuple[float, float]  # 95% confidence interval of the mean difference
    t: float  # t statistic of a − b (df = n − 1)
    p: float  # two-sided p-value
    cohen_dz: float  # mean(a − b) / sd(a − b)

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def paired_test(a, b) -> PairedTest:
    """Paired t-test of a against b (same length, one pair per trial; NaN pairs are dropped)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError("paired samples must be 1-D arrays of the same length")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    n = int(a.size)
    nan = float("nan")
    if n < 2:
        return PairedTest(n, float(a.mean()) if n else nan, float(b.mean()) if n else nan, nan, (nan, nan),
                          nan, nan, nan)
    # scipy.stats here, not at import: importing it costs about half a second, and this package is
    # imported by commands that never test anything (cbfgen simulate checks --horizon with
    # cbfgen.studies.executor, and names lane changes with cbfgen.studies.scenarios)
    from scipy import stats

    d = a - b
    sd = float(d.std(ddof=1))
    result = stats.ttest_rel(a, b)
    half = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
    mean = float(d.mean())
    return PairedTest(n, float(a.mean()), float(b.mean()), mean, (mean - half, mean + half),
                      float(result.statistic), float(result.pvalue), mean / sd if sd > 0 else nan)

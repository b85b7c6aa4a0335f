"""cbfgen.output.csvtext, the one CSV writer: what it writes reads back with the csv module to the same
fields and (with ``exact``) to the same doubles, and ``significant`` prints like ``%.<n>g``."""
from __future__ import annotations

import csv
import io
import math

import numpy as np

from cbfgen.output.csvtext import csv_text, exact, significant


def test_a_table_reads_back_to_its_fields_and_exact_floats_to_the_same_doubles(rng):
    values = [float(v) for v in rng.normal(size=20) * 10.0 ** rng.integers(-300, 300, size=20)]
    values += [0.1 + 0.2, -0.0, 5e-324, float("inf"), float("-inf")]
    rows = [[k, v, np.float64(v), "skipped: no room, H1 \"blocked\"\nthere"] for k, v in enumerate(values)]
    text = csv_text(["k", "x", "x64", "status"], rows)
    assert text.endswith("\n") and "\r" not in text
    header, *back = list(csv.reader(io.StringIO(text)))
    assert header == ["k", "x", "x64", "status"] and len(back) == len(rows)
    for (k, v, v64, status), line in zip(rows, back):
        assert line[0] == str(k) and line[3] == status  # the comma, quotes and line break survive
        assert float(line[1]) == v and float(line[2]) == v and math.copysign(1, float(line[1])) == math.copysign(1, v)
    assert csv_text(["x"], [[float("nan")]]) == "x\nnan\n"


def test_significant_prints_like_percent_g_and_leaves_integers_alone(rng):
    values = [float(v) for v in rng.normal(size=50) * 10.0 ** rng.integers(-12, 12, size=50)]
    values += [float("nan"), float("inf"), -0.0, 1.0, 123456789012.0]
    text = csv_text(["i", "v"], ([i, v] for i, v in enumerate(values)), number=significant(10))
    lines = text.splitlines()[1:]
    assert lines == [f"{i},{'%.10g' % v}" for i, v in enumerate(values)]
    assert exact(np.float32(0.1)) == repr(float(np.float32(0.1)))

"""CSV text: the one way cbfgen writes a CSV table.

Every table goes through the :mod:`csv` module (a field holding a comma, a quote or a line
break is quoted, so a skipped cell's reason cannot shift the columns), with ``\\n`` line ends,
and reaches the disk inside a folder written whole by :func:`cbfgen.output.atomic.write_folder`
(never seen half-written). Floats are printed by a formatter the table chooses: :func:`exact`
(the shortest text that reads back to the same double, for statistics that must recompute to
the last bit) or a fixed number of significant digits (:func:`significant`).
"""
from __future__ import annotations

import csv
import io
from typing import Callable, Iterable, Sequence

import numpy as np

__all__ = ["csv_text", "exact", "significant"]


def exact(value: float) -> str:
    """``repr`` of the value as a Python float: it reads back to the same double."""
    return repr(float(value))


def significant(digits: int) -> Callable[[float], str]:
    """A formatter printing ``digits`` significant digits (``%.<digits>g``: ``nan``, ``inf``)."""
    return f"%.{digits}g".__mod__  # a bound method: no Python frame per value


def csv_text(header: Sequence[str], rows: Iterable[Sequence], number: Callable[[float], str] = exact) -> str:
    """A CSV table as text: the header line, then one line per row.

    Parameters
    ----------
    header : sequence of str
        The column names.
    rows : iterable of sequences
        The rows; a float (Python or NumPy) is printed by ``number``, anything else by ``str``
        (an integer as its digits).
    number : callable
        How a float is printed; default :func:`exact`.

    Returns
    -------
    str
        The table, every line ended by ``\\n``.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([number(v) if isinstance(v, (float, np.floating)) else str(v) for v in row] for row in rows)
    return buffer.getvalue()

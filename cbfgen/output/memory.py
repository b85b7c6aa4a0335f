"""How much memory a run's outputs would take, and whether the machine has it (issue 23).

A run keeps its trajectory in memory until it writes it; one whose arrays cannot fit must be
refused before it starts ("the trajectory would need 2.9 TiB; use a shorter --horizon"), not end
in numpy's ``MemoryError`` after it has started. The callers (:func:`cbfgen.sim.run.checked_scenario`,
:meth:`cbfgen.traffic.TrafficSpec.validate`) estimate the bytes and raise the user error.
"""
from __future__ import annotations

import os

__all__ = ["physical_memory", "size_text", "too_big"]

_UNITS = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")


def physical_memory() -> int | None:
    """The machine's physical memory in bytes, or None where the system does not tell."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def size_text(nbytes: float) -> str:
    """``nbytes`` in binary units, to two digits: ``"2.9 TiB"``, ``"512 GiB"``.

    Parameters
    ----------
    nbytes : float
        A size in bytes; may be far past any unit (``1e300``), and is then shown in EiB.

    Returns
    -------
    str
        E.g. ``"512 B"``, ``"1.5 GiB"``, ``"2.9 TiB"``, ``"8.7e+281 EiB"``.
    """
    value, unit = float(nbytes), _UNITS[0]
    for unit in _UNITS:
        if value < 1024 or unit == _UNITS[-1]:
            break
        value /= 1024
    if unit == "B":
        return f"{value:.0f} B"
    if value < 10:
        return f"{value:.1f} {unit}"
    return f"{value:.0f} {unit}" if value < 1024 else f"{value:.2g} {unit}"


def too_big(nbytes: float, limit: int | None = None) -> bool:
    """Whether ``nbytes`` is more than ``limit`` (default: the machine's physical memory).

    Parameters
    ----------
    nbytes : float
        The estimated size of a run's arrays.
    limit : int, optional
        The bytes allowed; default :func:`physical_memory` (no limit when it is unknown).

    Returns
    -------
    bool
    """
    limit = physical_memory() if limit is None else limit
    return limit is not None and not (nbytes <= limit)

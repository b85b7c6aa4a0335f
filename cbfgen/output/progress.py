"""The progress bar of a long run (``cbfgen simulate``, ``cbfgen traffic``): on a terminal, only for
runs longer than a couple of seconds, on stderr, gone when the run ends."""
from __future__ import annotations

import sys

__all__ = ["progress_bar", "NoBar"]


class NoBar:
    """A progress bar that shows nothing (not a terminal, or asked for none)."""

    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(steps: int, show: bool, name: str):
    """A bar of ``steps`` steps labelled ``name`` (tqdm's), or a :class:`NoBar` when ``show`` is
    False. Either has ``update(n)`` and ``close()``."""
    if not show:
        return NoBar()
    from tqdm import tqdm  # tqdm only when a bar shows: a quiet run does not import it

    # delay: only runs longer than a couple of seconds show a bar at all.
    return tqdm(total=steps, desc=name, unit="step", delay=2.0, leave=False, file=sys.stderr)

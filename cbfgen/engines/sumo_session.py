"""One SUMO run's process: its input folder, starting SUMO (libsumo in-process, or a SUMO process
over TraCI), stepping it with SUMO's own error as one line, and closing it — what a trial of the
scenarios' :class:`cbfgen.engines.sumo.SumoEngine` and of the traffic ring's
:class:`cbfgen.engines.sumo_ring.SumoRing` share. What goes into the folder and what is read back
each step is theirs.

libsumo runs one simulation per process; several trials in SUMO at once are several SUMO
processes, each on its own TraCI connection (:func:`trial_api`).
"""
from __future__ import annotations

import contextlib
import io
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Callable

from cbfgen.engines.external import ExternalEngine
from cbfgen.engines.sumo_inputs import SumoError, first_error, sumo_api, sumo_binary
from cbfgen.sim.core import Traffic

__all__ = ["SumoSession", "SumoTrials", "trial_api"]


def trial_api(prefer: str, trials: int) -> str:
    """The API of each of ``trials`` SUMO runs at once: ``prefer`` for one; for several TraCI
    ("auto"), since libsumo runs one simulation per process (a :class:`SumoError` for "libsumo")."""
    if trials == 1 or prefer == "traci":
        return prefer
    if prefer == "libsumo":
        raise SumoError(f"libsumo runs one SUMO simulation per process: {trials} trials at once need "
                        "--sumo-api traci (or auto)")
    return "traci"


class SumoTrials(ExternalEngine):
    """What both SUMO engines share: one SUMO run per trial, kept in :attr:`roads` (each a
    :class:`SumoSession` with ``start``, ``info()``, ``files`` and ``close()``), started together
    and closed together; subclasses set ``seeds`` and ``api`` and write ``start`` and ``move``."""

    seeds: list[int]
    api: str
    roads: list

    def _start_roads(self, traffic: Traffic, open_road: Callable[[int, int, str], object]) -> None:
        """``open_road(b, seed, api)`` for every trial (it appends the road to :attr:`roads` and
        starts it); if one fails, every road opened so far is closed before the error goes on."""
        if len(self.seeds) != traffic.B:
            raise ValueError(f"{traffic.B} trials need {traffic.B} seeds, got {len(self.seeds)}")
        api = trial_api(self.api, traffic.B)
        try:
            for b, seed in enumerate(self.seeds):
                open_road(b, seed, api)
        except BaseException:
            self.close()
            raise

    @property
    def traci(self):
        """The first trial's SUMO API (its connection over TraCI), for tests that look inside."""
        return self.roads[0].traci

    def info(self, b: int) -> dict:
        return self.roads[b].info()

    def files(self, b: int) -> dict[str, str]:
        return {f"sumo/{name}": text for name, text in self.roads[b].files.items()}

    def close(self) -> None:
        for road in self.roads:
            road.close()


class SumoSession:
    """A SUMO run named ``scenario`` (in error messages) through ``api`` ("auto": libsumo if it
    is installed, else TraCI; a :class:`SumoError` saying how to install SUMO if neither is).

    Attributes
    ----------
    traci : module or traci.connection.Connection
        ``libsumo``, or over TraCI this run's own connection once started (the same API).
    constants : module
        The API's constants (``traci.constants``).
    api : {"libsumo", "traci"}
    """

    def __init__(self, scenario: str, api: str = "auto"):
        self.scenario = scenario
        self.module, self.api = sumo_api(api)
        self.traci, self.constants = self.module, self.module.constants
        self._open = False
        self._process = None  # the SUMO process, with TraCI
        self._folder: Path | None = None

    def make_folder(self) -> Path:
        """A fresh temporary folder for SUMO's inputs and log (removed by :meth:`close`)."""
        self._folder = Path(tempfile.mkdtemp(prefix="cbfgen-sumo-"))
        return self._folder

    def _launch(self) -> None:
        command = [sumo_binary("sumo"), "-c", str(self._folder / "run.sumocfg"),
                   "--error-log", str(self._folder / "sumo.log")]
        try:
            if self.api == "libsumo":
                self.traci.start(command)
            else:  # our own SUMO process, so that its console stays quiet (messages go to the log)
                from sumolib.miscutils import getFreeSocketPort

                port = getFreeSocketPort()
                process = subprocess.Popen(command + ["--remote-port", str(port)],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                self._process = process
                label = f"cbfgen-{id(self)}"  # a connection of its own: several runs may be open at once
                with contextlib.redirect_stdout(io.StringIO()):  # TraCI's "Retrying in 1 seconds"
                    self.module.init(port, label=label, proc=process, doSwitch=False)
                self.traci = self.module.getConnection(label)
        except Exception:
            raise SumoError(f"SUMO could not start scenario {self.scenario}: {first_error(self._log())}") from None
        self._open = True

    def _advance(self, doing: str) -> None:
        try:
            self.traci.simulationStep()
        except Exception as exc:  # libsumo's message is SUMO's; TraCI's is in the error log
            message = str(exc).strip()
            if self._process is not None:  # let the SUMO process finish writing its error log
                try:
                    self._process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self._process.kill()
            if not message or "connection" in message.lower() or message == "Process Error":
                message = first_error(self._log())
            self._open = False
            raise SumoError(f"SUMO could not {doing} scenario {self.scenario}: {message.rstrip('.')}") from None

    def _log(self) -> str:
        path = None if self._folder is None else self._folder / "sumo.log"
        return path.read_text() if path is not None and path.exists() else ""

    def close(self) -> None:
        """End SUMO (if it runs) and remove the input folder."""
        cut_short = False
        if self._open:
            self._open = False
            try:
                self.traci.close()  # with TraCI, waits for our SUMO process to end
            except Exception:  # a SUMO that already ended, or a close cut short (Ctrl-C)
                cut_short = True
        if self._process is not None and (cut_short or self._process.poll() is None):
            self._process.kill()  # never left running after us (issue 23: no orphans)
            self._process.wait()
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
            self._folder = None

"""The closed-loop highway simulator (docs/design.md §2, §4, §6): a two-phase tick (every car decides,
then the world steps, :mod:`.tick`), human IDM and lane changes, the CBF-QP controller, the
engines' protocol and registry (:mod:`.engine`), logging and output."""
from cbfgen.sim.config import NoiseConfig, RunOptions
from cbfgen.sim.engine import register_engine
from cbfgen.sim.run import SimulationResult, simulate

__all__ = ["simulate", "SimulationResult", "NoiseConfig", "RunOptions", "register_engine"]

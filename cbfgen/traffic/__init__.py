"""``cbfgen traffic``: role objectives applied to every robot of a ring road of hundreds of cars
(issue 13). :mod:`.draws` makes the cars, :mod:`.control` the robots' controls, :mod:`.run` the
loop on the simulator core, :mod:`.output` the files; docs/traffic.md is the user's page."""
from .draws import TrafficSpec, draw_traffic
from .run import TrafficResult, run_traffic

__all__ = ["TrafficSpec", "draw_traffic", "TrafficResult", "run_traffic"]

"""``cbfgen traffic``: role objectives applied to every robot of a ring road of hundreds of cars
(issue 13). :mod:`.draws` makes the cars, :mod:`.control` the robots' controls, :mod:`.run` the
loop on the simulator core, :mod:`.sumo_run` (with :mod:`.sumo_ring`) the loop with SUMO stepping
the ring, :mod:`.log` what both record, :mod:`.output` the files; docs/traffic.md is the user's page."""
from cbfgen.traffic.draws import TrafficSpec, draw_traffic
from cbfgen.traffic.run import TrafficResult, run_traffic
from cbfgen.traffic.sumo_run import run_traffic_sumo

__all__ = ["TrafficSpec", "draw_traffic", "TrafficResult", "run_traffic", "run_traffic_sumo"]

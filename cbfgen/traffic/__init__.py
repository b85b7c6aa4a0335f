"""``cbfgen traffic``: role objectives applied to every robot of a ring road of hundreds of cars
(issue 13). :mod:`.draws` makes the cars, :mod:`.control` the robots' controls, :mod:`.run` the
run (or a lockstep batch of its seeds) on the one tick with any engine (the built-in core, or SUMO's ring,
:mod:`cbfgen.engines.sumo_ring`), :mod:`.log` what it records, :mod:`.output` the files;
docs/traffic.md is the user's page."""
from cbfgen.traffic.draws import TrafficSpec, draw_traffic
from cbfgen.traffic.run import TrafficResult, check_engine, run_traffic, run_traffic_batch, run_traffic_sumo

__all__ = ["TrafficSpec", "draw_traffic", "TrafficResult", "run_traffic", "run_traffic_batch", "run_traffic_sumo",
           "check_engine"]

"""The engines that step the world, one module each, behind :class:`cbfgen.sim.engine.Engine`."""

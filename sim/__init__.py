"""dexelmill.sim: G-code interpreter, tools, stock, simulation, analysis, reports, CLI."""

"""The fmpy-based co-simulation master, scenarios, metrics, plots, reports and the ``orchestrate`` CLI."""

"""The orchestrator of the deformable-hopper co-simulation, by job: engine (the co-simulation
algorithm over slaves), packaging (making and opening FMUs), reference (the monolithic engine),
runs (a scenario's runs: spec, wiring, execution, results, checkpoints), studies (sweeps),
interop (SSP and other FMI engines), app (command line, plots, report)."""

__version__ = "0.2.0"

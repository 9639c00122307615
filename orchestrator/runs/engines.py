"""The one registry of engines a run can use: what each is (this table, read by the scenario
checks and the sweeps) and, once its module is imported, the function that runs it.

The co-simulation and the reference engine are implemented in this package (runs.execute binds
them); the foreign engines by orchestrator.interop, which binds its own when imported (the
command line imports it). A runner is called as run(spec, work_dir, progress=..., plan=...) and
returns a runs.results.RunResult, whatever happened."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EngineInfo:
    description: str
    fmus: bool = True          # needs the built FMUs
    checkpoints: bool = False  # can write checkpoints and resume
    sweeps: bool = False       # may run sweep points
    schedules: bool = True     # applies a run's set-point changes ([[setpoints.change]])
    provider: str = "orchestrator.runs"


ENGINES = {
    "cosim": EngineInfo("the three FMUs through our master (fmpy)", checkpoints=True, sweeps=True),
    "reference": EngineInfo("the monolithic reference engine (solve_ivp with events)", fmus=False, sweeps=True),
    "ecos": EngineInfo("the SSP exported from the scenario, run by the C++ engine ecos",
                       provider="orchestrator.interop", schedules=False),
    "fmpy-ssp": EngineInfo("the SSP exported from the scenario, run by fmpy.ssp.simulate_ssp",
                           provider="orchestrator.interop", schedules=False),
    "libcosim": EngineInfo("the SSP exported from the scenario, run by libcosim (libcosimpy)",
                           provider="orchestrator.interop", schedules=False),
}
_RUNNERS: dict = {}


def bind(name: str, runner) -> None:
    """Bind the implementation of a registered engine."""
    if name not in ENGINES:
        raise KeyError("engine %r is not in runs.engines.ENGINES" % name)
    _RUNNERS[name] = runner


def schedule_refusal(spec, name: str) -> str | None:
    """Why engine `name` cannot run `spec` as written (it changes its set points and the engine
    runs an exported SSP, which carries only the initial ones), or None."""
    if not spec.schedule or ENGINES[name].schedules:
        return None
    return ("run %r changes its set points %d times ([[setpoints.change]]); engine %r runs the exported SSP, which "
            "carries only the initial set points, so it would run another experiment: use engine cosim, or a "
            "scenario without the changes" % (spec.name, len(spec.schedule), name))


def runner(name: str):
    """The function that runs engine `name`; a clear error when it is unknown or its
    provider has not been imported."""
    if name not in ENGINES:
        raise ValueError("engine = %r: must be one of %s" % (name, ", ".join(ENGINES)))
    if name not in _RUNNERS:
        raise ValueError("engine %r is provided by %s, which is not imported" % (name, ENGINES[name].provider))
    return _RUNNERS[name]

"""Tier 4: co-simulation of the three FMUs against the monolithic reference engine, for every
coupling scheme, and the shipped Fig. 7 run (the default scheme: contact-adaptive steps)
against the accuracy target of the performance work."""
import pytest

from orchestrator.runs.reference_run import run_reference
from orchestrator.runs.spec import parse_scenario
from orchestrator.runs.wiring import run_cosim

pytestmark = pytest.mark.slow


def both(data, tmp_path):
    spec = parse_scenario(data).runs[0]
    return run_cosim(spec, str(tmp_path), progress=False), run_reference(spec, str(tmp_path), progress=False)


def test_hopping_in_place_until_the_hops_die_out(tmp_path):
    """(a) vx0 = 0, touchdown angle 0, no torque, stiff ground: every apex within 1 mm."""
    data = {"run": {"t_end": 6.0}, "robot": {"vx0": 0.0}, "terrain": {"k_g": 4e5, "a": 0.0},
            "controller": {"mode": 2, "gamma_td_fixed": 0.0, "tau_s_fixed": 0.0}}
    co, ref = both(data, tmp_path)
    assert co.outcome.ok and ref.outcome.ok
    assert len(ref.hops) >= 20, "the hops die out within the run"
    assert ref.hops[-1]["t"] < 5.5, "no hop in the last half second: the hopping has died out"
    assert len(co.hops) == len(ref.hops)
    worst = max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(co.hops, ref.hops))
    assert worst < 1e-3


ADAPTIVE = {"step": 2e-4, "step_stance": 2e-3, "step_flight": 1e-2}


# Fixed step 1e-4 s unless ADAPTIVE. Jacobi hands the terrain the foot state of the step's
# start, so the ground force reaches the robot one step late; it gets a looser bound.
@pytest.mark.parametrize("algorithm, coupling, steps, tol_h", [
    ("gauss-seidel", "jacobian", {}, 1e-3), ("gauss-seidel", "jacobian", ADAPTIVE, 1e-3),
    ("gauss-seidel", "zoh", {}, 1e-3), ("gauss-seidel", "extrapolation", {}, 1e-3),
    ("jacobi", "jacobian", {}, 2e-3), ("jacobi", "zoh", {}, 2e-3), ("jacobi", "extrapolation", {}, 2e-3)])
def test_running_first_four_hops(tmp_path, algorithm, coupling, steps, tol_h):
    """(b) fixed touchdown angle and stance torque: the first four apexes within 1 mm in height
    and 0.01 m/s in speed at the default scheme (an open-loop gait drifts, later hops magnify
    any difference)."""
    data = {"run": {"t_end": 3.0, "max_hops": 4, "algorithm": algorithm, "coupling": coupling, **steps},
            "robot": {"vx0": 1.0, "max_substep": 4e-4 if steps else 2e-5}, "terrain": {"k_g": 4e5, "a": 0.0},
            "controller": {"mode": 2, "gamma_td_fixed": 0.14, "tau_s_fixed": -1.0}}
    co, ref = both(data, tmp_path)
    assert co.outcome.ok and ref.outcome.ok
    assert [h["hop"] for h in co.hops] == [h["hop"] for h in ref.hops] == [0, 1, 2, 3, 4]
    for a, b in zip(co.hops, ref.hops):
        assert a["apex_height"] == pytest.approx(b["apex_height"], abs=tol_h)
        assert a["apex_vx"] == pytest.approx(b["apex_vx"], abs=0.01)
    assert co.hops[-1]["x"] > 0.8, "it ran forward"


def test_fig5_drop_cosimulated_matches_the_reference(tmp_path):
    from pathlib import Path

    from orchestrator.runs.spec import load_scenario
    spec = load_scenario(str(Path(__file__).resolve().parents[2] / "scenarios" / "fig5.toml")).runs[0]
    co, ref = run_cosim(spec, str(tmp_path), progress=False), run_reference(spec, str(tmp_path), progress=False)
    assert co.hops[-1]["hop"] == ref.hops[-1]["hop"] == 1
    assert co.hops[-1]["apex_height"] == pytest.approx(ref.hops[-1]["apex_height"], abs=1e-4)
    # the co-simulated terrain saw the recompressions too
    idx = co.header.index("terrain.impact_index")
    assert co.samples[:, idx].max() >= 4


def test_energy_residual_monitors_the_coupling_error(tmp_path):
    """Per hop, the ground's work on the robot and the terrain's absorbed energy cancel exactly
    in the monolithic solution; in co-simulation the residual is the coupling error, and it
    grows when the coupling gets coarser."""
    from orchestrator.runs.hops import add_residuals
    data = {"run": {"t_end": 2.0, "max_hops": 3}, "robot": {"vx0": 1.0}, "terrain": {"k_g": 4e5, "a": 0.5},
            "controller": {"mode": 2, "gamma_td_fixed": 0.14, "tau_s_fixed": -1.0}}
    fine = parse_scenario(data).runs[0]
    coarse = parse_scenario(dict(data, run={"t_end": 2.0, "max_hops": 3, "step": 5e-4, "coupling": "zoh"})).runs[0]
    ref = run_reference(fine, str(tmp_path))
    co_fine, co_coarse = (run_cosim(s, str(tmp_path), progress=False) for s in (fine, coarse))
    worst = {k: max(abs(r["E_residual"]) for r in add_residuals(res.hops)) for k, res in
             (("ref", ref), ("fine", co_fine), ("coarse", co_coarse))}
    work = ref.hops[-1]["E_act"] / 3
    assert worst["ref"] < 1e-8 * work
    assert worst["fine"] < 1e-3 * work
    assert worst["coarse"] > 5 * worst["fine"]


def test_fig7_xmp_as_shipped_meets_the_accuracy_target(tmp_path):
    """The shipped Fig. 7 x-MP run (default scheme: the robot's look-ahead) against the reference engine at rtol 1e-10:
    every apex within 0.5 mm in height and 0.005 m/s in speed, the same number of hops, and
    no long flight step that ended in a contact."""
    from pathlib import Path

    from orchestrator.runs.spec import load_scenario
    spec = next(r for r in load_scenario(str(Path(__file__).resolve().parents[2] / "scenarios" / "fig7.toml")).runs
                if r.name == "xmp")
    co, ref = run_cosim(spec, str(tmp_path), progress=False), run_reference(spec, str(tmp_path), progress=False)
    assert co.outcome.ok and ref.outcome.ok
    assert len(co.hops) == len(ref.hops) > 60
    assert co.late_contacts == 0
    assert max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(co.hops, ref.hops)) < 5e-4
    assert max(abs(a["apex_vx"] - b["apex_vx"]) for a, b in zip(co.hops, ref.hops)) < 5e-3
    # the energy bookkeeping closes hop by hop with stance steps of up to 2e-2 s: the terrain
    # takes its damping loss as the robot integrated it along its substeps (law_damping;
    # 3e-5 J measured, and 0.39 mJ a hop from the reference engine's loss). Integrated by the
    # terrain along a cubic through its samples it was 3.7e-3 J; by the trapezoidal rule on
    # the samples 2.2e-2 J.
    from orchestrator.runs.hops import add_residuals
    assert spec.coupling == "law" and spec.step_stance >= 1e-2
    assert max(abs(r["E_residual"]) for r in add_residuals(co.hops)) < 3e-4
    per_hop = lambda rows: [b["E_terrain_damping"] - a["E_terrain_damping"] for a, b in zip(rows, rows[1:])]
    assert max(abs(a - b) for a, b in zip(per_hop(co.hops), per_hop(ref.hops))) < 1e-3


def test_the_bounds_meet_the_accuracy_target_in_more_steps(tmp_path):
    """Fig. 7 x-MP with `flight_lookahead = false` (the bounds end the flight and stance steps,
    the default before session 8): every apex within 0.5 mm and 0.005 m/s of the reference
    engine, no late contact, the energy residual within 0.3 mJ a hop (3e-5 J measured); the
    default, the robot's look-ahead, takes at most 0.7 of its steps (0.63 measured)."""
    import dataclasses
    from pathlib import Path

    from orchestrator.runs.hops import add_residuals
    from orchestrator.runs.spec import load_scenario
    spec = next(r for r in load_scenario(str(Path(__file__).resolve().parents[2] / "scenarios" / "fig7.toml")).runs
                if r.name == "xmp")
    assert spec.flight_lookahead   # on by default
    bounds = run_cosim(dataclasses.replace(spec, flight_lookahead=False), str(tmp_path), progress=False)
    co, ref = run_cosim(spec, str(tmp_path), progress=False), run_reference(spec, str(tmp_path), progress=False)
    assert bounds.outcome.ok and len(bounds.hops) == len(ref.hops) > 60 and bounds.late_contacts == 0
    assert max(abs(a["apex_height"] - b["apex_height"]) for a, b in zip(bounds.hops, ref.hops)) < 5e-4
    assert max(abs(a["apex_vx"] - b["apex_vx"]) for a, b in zip(bounds.hops, ref.hops)) < 5e-3
    assert max(abs(r["E_residual"]) for r in add_residuals(bounds.hops)) < 3e-4
    assert co.outcome.steps < 0.7 * bounds.outcome.steps


def test_a_run_reads_each_slave_once_a_step_for_each_type(tmp_path, monkeypatch):
    """The recorded outputs are read with the watched ones (a run records at nearly every
    step): one FMI get per slave and variable type a step (7: robot Real, Integer, Boolean;
    terrain Real, Integer; controller Real, Integer), and the Integer inputs set only when they
    change (the terrain's law: a few times a hop), so fewer than 5 FMI sets a step."""
    import dataclasses

    from orchestrator.engine import fmu
    from orchestrator.runs.spec import load_scenario

    counts = {"get": 0, "set": 0}
    reader, writer = fmu.FmuSlave.reader, fmu.FmuSlave._writer

    def counted(kind, make):
        def build(*a, **k):
            inner = make(*a, **k)

            def call(*args):
                counts[kind] += 1
                return inner(*args)
            return call
        return build

    monkeypatch.setattr(fmu.FmuSlave, "reader", counted("get", reader))
    monkeypatch.setattr(fmu.FmuSlave, "_writer", counted("set", writer))
    spec = dataclasses.replace(load_scenario("scenarios/fig7.toml").runs[1], t_end=2.0)
    res = run_cosim(spec, str(tmp_path), progress=False)
    steps = res.outcome.steps
    assert res.outcome.reason == "t_end" and steps > 100
    assert 7 * steps <= counts["get"] <= 7 * steps + 30   # (+ initialization and one-off reads)
    assert 3 * steps <= counts["set"] < 3.3 * steps       # the 3 Real sets, and the law's switches

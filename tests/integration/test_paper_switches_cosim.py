"""Tier 4: the paper scenarios (short versions) in both engines, the sampled gait integrals
(meters = 0) against the metered ones at a fixed small step, and the sensor model's wiring."""
import copy
from pathlib import Path

import pytest

from orchestrator.runs.metrics import region_stats, regions
from orchestrator.runs.reference_run import run_reference
from orchestrator.runs.spec import load_scenario, parse_scenario
from orchestrator.runs.wiring import run_cosim

ROOT = Path(__file__).resolve().parent.parent.parent
pytestmark = pytest.mark.slow


def spec_of(name, run, **run_opts):
    spec = copy.deepcopy(next(r for r in load_scenario(str(ROOT / "scenarios" / (name + ".toml"))).runs
                              if r.name == run))
    for k, v in run_opts.items():
        setattr(spec, k, v)
    return spec


def worst(a, b):
    n = min(len(a.hops), len(b.hops))
    return (max(abs(x["apex_height"] - y["apex_height"]) for x, y in zip(a.hops[:n], b.hops[:n])),
            max(abs(x["apex_vx"] - y["apex_vx"]) for x, y in zip(a.hops[:n], b.hops[:n])))


def test_fig7_paper_xmp_settles_off_target_in_both_engines(tmp_path):
    """The x-MP as published (15 hops on the stiff ground): high and slow, in co-simulation and in
    the reference engine alike (the switches reach the FMU); ours on the same hops is on target."""
    paper = spec_of("fig7_paper", "xmp", max_hops=15, t_end=4.0)
    assert paper.controller == {"mode": 1, "ident": 1, "servo_loss": 0, "apex_target": 0, "apex_correction": 0,
                                "td_friction": 0} and paper.terrain["ye_rule"] == 1
    co, ref = run_cosim(paper, str(tmp_path), progress=False), run_reference(paper, str(tmp_path), progress=False)
    assert co.outcome.ok and ref.outcome.ok and len(co.hops) == len(ref.hops) == 16
    dh, dv = worst(co, ref)
    assert dh < 5e-4 and dv < 5e-3
    for res in (co, ref):
        st = region_stats(regions(res.hops)[0][3])
        assert 2e-3 < st["dh"] < 4e-3 and -0.075 < st["dv"] < -0.05, st      # +2.7 mm, -0.063 m/s measured
    ours = run_cosim(spec_of("fig7", "xmp", max_hops=15, t_end=4.0), str(tmp_path), progress=False)
    st = region_stats(regions(ours.hops)[0][3])
    assert abs(st["dh"]) < 5e-4 and abs(st["dv"]) < 5e-3


def test_fig8_paper_runs_onto_deforming_ground_in_both_engines(tmp_path, monkeypatch):
    """25 hops: the stiff region and the first of the soft ground with max lambda 2, where the
    paper's eq. (10) (ye_rule = 1) is in force; the engines agree hop by hop, within the
    accuracy target (0.112 mm, 0.0018 m/s measured). The paper's identification needs no 2 ms
    stance steps while the body rises (the k_rise limit the policy once had for it): with the
    limit, the same apexes to 1e-7 m (1.3e-10 m, 2.2e-9 m/s measured) in a quarter more steps."""
    from orchestrator.runs import wiring

    paper = spec_of("fig8_paper", "xmp", max_hops=25, t_end=6.0)
    co, ref = run_cosim(paper, str(tmp_path), progress=False), run_reference(paper, str(tmp_path), progress=False)
    assert co.outcome.ok and ref.outcome.ok
    assert any(h["a"] == 1.0 for h in co.hops[1:]), "reached the deforming ground"
    dh, dv = worst(co, ref)
    assert dh < 5e-4 and dv < 5e-3

    shipped = wiring.step_policy

    def limited(spec):   # the old limit: k_handover ticks at most once the body rises
        policy = shipped(spec)
        policy.k_rise = policy.k_handover
        return policy
    monkeypatch.setattr(wiring, "step_policy", limited)
    old = run_cosim(paper, str(tmp_path), progress=False)
    assert old.outcome.ok and len(old.hops) == len(co.hops)
    dh, dv = worst(co, old)
    assert dh < 1e-7 and dv < 1e-6
    assert co.outcome.steps < 0.85 * old.outcome.steps, (co.outcome.steps, old.outcome.steps)   # 451 and 560


def test_sampled_integrals_agree_with_the_meters_at_a_fixed_small_step(tmp_path):
    """meters = 0 (trapezoidal sums of the sensor samples) against meters = 1 (the robot's
    energy meters) at a fixed 1e-4 s: every apex within the accuracy target (0.5 mm, 0.005 m/s),
    and within it of the reference engine."""
    base = spec_of("fig7", "xmp", max_hops=14, t_end=3.5, step=1e-4, step_stance=None, step_flight=None)
    base.robot["max_substep"] = 2e-5
    sampled, metered = copy.deepcopy(base), copy.deepcopy(base)
    sampled.controller["meters"], metered.controller["meters"] = 0, 1
    a, b = run_cosim(sampled, str(tmp_path), progress=False), run_cosim(metered, str(tmp_path), progress=False)
    assert a.outcome.ok and b.outcome.ok and len(a.hops) == len(b.hops) == 15
    dh, dv = worst(a, b)
    assert dh < 5e-4 and dv < 5e-3
    assert dh > 0.0, "the sums differ from the meters (meters = 0 took effect)"
    ref = run_reference(base, str(tmp_path), progress=False)
    dh, dv = worst(a, ref)
    assert dh < 5e-4 and dv < 5e-3


def test_meters_zero_is_a_valid_scenario_key():
    spec = parse_scenario({"controller": {"mode": 1, "meters": 0}}).runs[0]
    assert spec.controller["meters"] == 0


def test_the_sensor_model_with_no_noise_keeps_the_gait_and_noise_moves_it(tmp_path):
    """Sensor outputs wired, every noise zero: the force sensor reads the force the robot
    integrated (one step behind at first contact), the apexes stay within 0.2 mm and 0.002 m/s
    of the true-signal run; with noise they move, and the same seed gives the same run."""
    base = spec_of("fig7", "xmp", max_hops=12, t_end=3.0)
    ideal = copy.deepcopy(base)
    ideal.robot["sensor_noise_F"] = 0.0
    noisy = copy.deepcopy(base)
    noisy.robot.update(sensor_seed=2, sensor_noise_F=0.1, sensor_noise_gamma=1e-4, sensor_noise_v=1e-3)
    r0, r1, r2, r3 = (run_cosim(s, str(tmp_path), progress=False) for s in (base, ideal, noisy, noisy))
    assert all(r.outcome.ok for r in (r0, r1, r2))
    dh, dv = worst(r0, r1)
    assert dh < 2e-4 and dv < 2e-3
    dh, dv = worst(r0, r2)
    assert dh > 1e-6 and dh < 2e-3
    assert [h["apex_height"] for h in r2.hops] == [h["apex_height"] for h in r3.hops]


def test_the_reference_engine_reads_the_same_sensor_model(tmp_path):
    """Ideal sensor parameters leave the reference engine's run exactly as it was; noisy ones
    change it (the controller reads the readings there too)."""
    base = spec_of("fig7", "xmp", max_hops=4, t_end=1.5)
    ideal, noisy = copy.deepcopy(base), copy.deepcopy(base)
    ideal.robot["sensor_noise_F"] = 0.0
    noisy.robot.update(sensor_seed=2, sensor_noise_gamma=1e-3, sensor_noise_v=1e-2)
    r0, r1, r2 = (run_reference(s, str(tmp_path), progress=False) for s in (base, ideal, noisy))
    assert [h["apex_height"] for h in r0.hops] == [h["apex_height"] for h in r1.hops]
    assert r2.outcome.ok and worst(r0, r2)[0] > 1e-6

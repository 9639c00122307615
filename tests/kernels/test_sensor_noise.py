"""Tier 1: the robot's sensor model (robot_fmu/sensors.py): statistics of the seeded noise,
its hold over a sensor period, quantization, the ideal case, and parameter errors; tier 2: the
robot slave's *_sensor outputs are these readings of its own outputs at the end of the step."""
import math
import statistics

import pytest

from robot_fmu.sensors import (
    CH_F,
    CH_GAMMA,
    CH_VX,
    SensorParameterError,
    SensorParams,
    measure,
    quantize,
    sample_index,
    standard_normal,
)

N = 20000


def test_draws_are_standard_normal_and_channels_independent():
    xs = [standard_normal(7, CH_F, k) for k in range(N)]
    ys = [standard_normal(7, CH_GAMMA, k) for k in range(N)]
    # the sample mean of N(0,1) has sd 1/sqrt(N) = 0.007; the sample sd about 0.005
    assert abs(statistics.fmean(xs)) < 0.03
    assert statistics.pstdev(xs) == pytest.approx(1.0, abs=0.025)
    assert abs(statistics.correlation(xs, ys)) < 0.03
    assert abs(statistics.correlation(xs[:-1], xs[1:])) < 0.03          # successive samples too
    # tails of a Gaussian: P(|x| > 2) = 0.0455, P(|x| > 3) = 0.0027
    assert sum(abs(x) > 2 for x in xs) / N == pytest.approx(0.0455, abs=0.006)
    assert sum(abs(x) > 3 for x in xs) / N == pytest.approx(0.0027, abs=0.0015)


def test_noise_is_held_over_a_period_and_fixed_by_the_seed():
    p = SensorParams(seed=3, period=1e-3, noise_F=2.0)
    read = lambda t, q=p: measure(10.0, 0.0, 0.0, 0.0, 0.0, 0.0, t, q)[0]
    assert read(0.0041) == read(0.0049) == read(0.004) != read(0.0051)
    assert read(0.0041) == pytest.approx(10.0 + 2.0 * standard_normal(3, CH_F, 4), rel=1e-15)
    assert read(0.0041) != read(0.0041, SensorParams(seed=4, period=1e-3, noise_F=2.0))
    assert sample_index(3 * 0.1, 0.1) == 3            # 0.30000000000000004 / 0.1 lands in sample 3


def test_quantization_rounds_to_the_resolution():
    assert quantize(5.26, 0.5) == 5.5 and quantize(5.24, 0.5) == 5.0 and quantize(-0.3, 0.25) == -0.25
    p = SensorParams(quant_F=0.5, quant_gamma=1e-3)
    for k in range(200):
        F, g = 12.3 * math.sin(k), 0.2 * math.cos(k)
        mF, mg = measure(F, g, 0.0, 0.0, 0.0, 0.0, k * 1e-3, p)[:2]
        assert abs(mF - F) <= 0.25 + 1e-12 and abs(mg - g) <= 5e-4 + 1e-12
        assert mF / 0.5 == pytest.approx(round(mF / 0.5), abs=1e-9)


def test_velocity_noise_reaches_body_and_foot_alike_and_level_scales_it():
    p = SensorParams(seed=1, noise_v=0.01)
    vals = (0.0, 0.1, 0.8, -0.2, 0.3, 0.5)
    out = measure(*vals, 0.0123, p)
    dvx = out[2] - 0.8
    assert dvx == pytest.approx(0.01 * standard_normal(1, CH_VX, 12), rel=1e-12)
    assert out[4] - 0.3 == pytest.approx(dvx, abs=1e-15)
    assert out[5] - 0.5 == pytest.approx(out[3] + 0.2, abs=1e-15)
    assert out[:2] == vals[:2]                                   # force and angle untouched
    half = measure(*vals, 0.0123, SensorParams(seed=1, noise_v=0.01, level=0.5))
    assert half[2] - 0.8 == pytest.approx(0.5 * dvx, rel=1e-12)


def test_ideal_sensors_read_the_true_values():
    vals = (6.1, 0.12, 0.8, -0.3, 0.2, 0.4)
    assert measure(*vals, 0.5, SensorParams()) == vals
    assert measure(*vals, 0.5, SensorParams(noise_F=1.0, noise_v=0.1, level=0.0)) == vals
    assert SensorParams(noise_F=1.0, level=0.0).ideal and not SensorParams(quant_F=0.1, level=0.0).ideal


@pytest.mark.parametrize("kw, name", [({"seed": -1}, "sensor_seed"), ({"seed": 1.5}, "sensor_seed"),
                                      ({"period": 0.0}, "sensor_period"), ({"noise_F": -1.0}, "sensor_noise_F"),
                                      ({"quant_gamma": math.nan}, "sensor_quant_gamma"),
                                      ({"noise_v": math.inf}, "sensor_noise_v"), ({"level": -0.1}, "sensor_level")])
def test_bad_parameters_name_the_variable(kw, name):
    with pytest.raises(SensorParameterError, match=r"robot parameter %s = " % name):
        SensorParams(**kw)


def test_robot_slave_outputs_the_readings_of_its_own_state():
    from robot_fmu.robot_slave import RobotSlave
    s = RobotSlave(instance_name="r", resources=".")
    s.sensor_seed, s.sensor_noise_F, s.sensor_noise_gamma, s.sensor_noise_v = 5, 1.0, 1e-3, 0.01
    s.sensor_quant_gamma = 2e-4
    s.setup_experiment(0.0)
    s.exit_initialization_mode()
    p = SensorParams(seed=5, noise_F=1.0, noise_gamma=1e-3, noise_v=0.01, quant_gamma=2e-4)
    t, h = 0.0, 2e-4
    for n in range(30):
        s.tau = 0.5
        assert s.do_step(t, h) is not False
        t = (n + 1) * h
        want = measure(0.0, s.gamma, s.vx, s.vy, s.foot_vx, s.foot_vy, t, p)
        got = (s.F_g_sensor, s.gamma_sensor, s.vx_sensor, s.vy_sensor, s.foot_vx_sensor, s.foot_vy_sensor)
        assert got == want
    assert s.gamma_sensor != s.gamma and s.vx_sensor != s.vx


def test_robot_slave_rejects_a_bad_sensor_parameter():
    from robot_fmu.robot_slave import RobotSlave
    s = RobotSlave(instance_name="r", resources=".")
    s.sensor_noise_F = -2.0
    s.setup_experiment(0.0)
    assert s.exit_initialization_mode() is False
    assert s.status == 3

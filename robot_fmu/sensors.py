"""Sensors as a robot has them: seeded noise and quantization on what the controller reads.

Three channels, as a hopping robot measures them:
- the foot force sensor: F_g in N, noise of standard deviation noise_F, resolution quant_F;
- the hip joint encoder: the leg angle gamma in rad, noise noise_gamma, resolution quant_gamma;
- the body velocity estimate: vx, vy in m/s, noise noise_v (the same error reaches the foot
  velocities, which a robot forms as the body velocity plus the leg's own motion).
The other signals (heights, leg length, rates) are read as they are.

The noise is a pure function of the seed, the channel and the sample index k = floor(t / period):
a Gaussian draw held over each sensor period (the sensor's sample time and the noise's
correlation time), from a counter-based generator (splitmix64 of seed, channel and k; Box-
Muller). So it needs no state (an FMU state restores it bit for bit), does not depend on the
host's step, and two engines that read the sensors at the same times get the same readings.
Quantization rounds the noisy value to the nearest multiple of the resolution. With every noise
and resolution zero, measure returns its inputs unchanged.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

M64 = (1 << 64) - 1
CH_F, CH_GAMMA, CH_VX, CH_VY = 1, 2, 3, 4
"""Channel numbers in the generator's key (one independent stream each)."""


class SensorParameterError(ValueError):
    """An invalid sensor parameter; the message names the parameter and its value."""


@dataclass(frozen=True)
class SensorParams:
    """seed: integer seed of the noise (>= 0). period: sensor sample period, s (> 0; the noise is
    held over it). noise_F, quant_F: foot force sensor noise (standard deviation) and resolution,
    N. noise_gamma, quant_gamma: hip encoder noise and resolution, rad. noise_v: body velocity
    estimate noise, m/s. All noises and resolutions >= 0; zero means an ideal channel.
    level: multiplies the three noise standard deviations (not the resolutions), >= 0: one knob
    for studies of the noise level (sweeps/noise.toml)."""

    seed: int = 0
    period: float = 1e-3
    noise_F: float = 0.0
    quant_F: float = 0.0
    noise_gamma: float = 0.0
    quant_gamma: float = 0.0
    noise_v: float = 0.0
    level: float = 1.0

    def __post_init__(self):
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or not 0 <= self.seed <= M64:
            raise SensorParameterError("robot parameter sensor_seed = %r: must be an integer in [0, 2^64)"
                                       % (self.seed,))
        for name in ("period", "noise_F", "quant_F", "noise_gamma", "quant_gamma", "noise_v", "level"):
            value = getattr(self, name)
            ok = (not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value)
                  and (value > 0 if name == "period" else value >= 0))
            if not ok:
                raise SensorParameterError("robot parameter sensor_%s = %r: must be %s and finite" % (
                    name, value, "positive" if name == "period" else "non-negative"))

    @property
    def ideal(self) -> bool:
        """Every channel reads the true value."""
        return not (self.level * (self.noise_F or self.noise_gamma or self.noise_v) or self.quant_F or self.quant_gamma)


def _mix(x: int) -> int:
    """splitmix64's finalizer: a bijection of 64-bit integers that scatters nearby keys."""
    x = (x + 0x9E3779B97F4A7C15) & M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & M64
    return x ^ (x >> 31)


def standard_normal(seed: int, channel: int, k: int) -> float:
    """The k-th draw of N(0, 1) of a channel: Box-Muller on two uniforms from the hashed key."""
    h = _mix(_mix(_mix(seed) ^ channel) ^ (k & M64))
    h2 = _mix(h)
    u1 = ((h >> 11) + 1) * 2.0 ** -53          # in (0, 1]: the logarithm is finite
    u2 = (h2 >> 11) * 2.0 ** -53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def sample_index(t: float, period: float) -> int:
    """The sensor sample that time t (s) falls in (a hair of tolerance: t = n h computed in
    floating point may land just below a period boundary)."""
    return int(math.floor(t / period + 1e-9))


def quantize(value: float, resolution: float) -> float:
    """value rounded to the nearest multiple of resolution (unchanged for resolution 0)."""
    return resolution * round(value / resolution) if resolution > 0.0 else value


def measure(F_g: float, gamma: float, vx: float, vy: float, foot_vx: float, foot_vy: float, t: float,
            p: SensorParams) -> tuple[float, float, float, float, float, float]:
    """The readings (F_g, gamma, vx, vy, foot_vx, foot_vy) at time t of the true values."""
    if p.ideal:
        return F_g, gamma, vx, vy, foot_vx, foot_vy
    k = sample_index(t, p.period)
    sF, sg, sv = p.level * p.noise_F, p.level * p.noise_gamma, p.level * p.noise_v
    F = F_g + sF * standard_normal(p.seed, CH_F, k) if sF else F_g
    g = gamma + sg * standard_normal(p.seed, CH_GAMMA, k) if sg else gamma
    dvx = sv * standard_normal(p.seed, CH_VX, k) if sv else 0.0
    dvy = sv * standard_normal(p.seed, CH_VY, k) if sv else 0.0
    return (quantize(F, p.quant_F), quantize(g, p.quant_gamma), vx + dvx, vy + dvy, foot_vx + dvx, foot_vy + dvy)

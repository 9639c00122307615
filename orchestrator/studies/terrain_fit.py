"""Terrain parameters from measurements: least-squares fits of the contact models to data.

Two forms of data (CSV, SI units, the conventions of the terrain FMU, docs/physics.md, section 1):

- contact form: columns `t` [s], `foot_y` [m] (foot height, the undeformed surface at 0, up
  positive), `foot_vy` [m/s], `F_g` [N] (vertical ground force on the foot), optionally
  `foot_x` [m] for several spots (touchdowns closer than the footprint share one spot). The model
  is the terrain kernel itself (terrain_fmu.contact.Terrain) replayed along the measured foot
  path; the residuals are its force minus the measured force.
- drop-test form: columns `t` [s] and `y` [m] only, the height of a falling mass's contact point
  above the undeformed surface. The model is the mass (given, `mass`) falling under gravity onto
  the kernel, simulated by the event-driven reference engine from a fitted initial height and
  velocity; the residuals are heights. Heights alone fix the force only per unit mass, so the
  mass must be given.

What the data identify (each is checked, and a fit that cannot be meaningful is refused with
IdentifiabilityError naming what to fix, `fix={...}` or `--fix NAME=VALUE`):

- a and beta (eq. 8) enter through lambda_r^i = 1 + a (1 - exp(-i beta)). One impact instance
  per spot gives lambda_r^1 only: a single impact cannot separate a from beta. Instances
  i = 1, 2, ... on one spot (repeated impacts, recompressions) give the curve and both.
- With no permanent deformation in the data (a consistent with 0), beta has no effect: the fit
  is repeated with a = 0 and beta is not reported (the ground is Hunt-Crossley, model 1).
- k_g and n: the force k_g y^n seen over a narrow band of depths (small, shallow impacts whose
  lower part is lost in the noise) fixes k_g y_typ^n, not k_g and n apart; the fit refuses when
  k_g is undetermined to better than a factor of 2 or n to +-0.25, and warns at a strong
  correlation. Fixing n (e.g. 1.5, Hertz) makes k_g meaningful.
- A rank-deficient Jacobian (a parameter with no effect on the data) is refused by name.

Uncertainties: standard errors from the Jacobian at the solution, cov = s^2 (J^T W J)^-1 with
s^2 the residual variance (W the robust loss's weights, 1 for the linear loss), and optionally
from a residual bootstrap (refits to the fitted curve plus resampled residuals).

Parameters per model (terrain_fmu.params): 0 viscoplastic k_g, c_a, n, a, beta; 1 Hunt-Crossley
k_g, c_a, n; 2 Kelvin-Voigt k_g [N/m], c_a (n = 1).
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from terrain_fmu.contact import Terrain
from terrain_fmu.params import (
    MODEL_HUNT_CROSSLEY,
    MODEL_KELVIN_VOIGT,
    MODEL_VISCOPLASTIC,
    MODELS,
    TerrainParameterError,
    TerrainParams,
)

from ..reference.engine import ReferenceEngine, stop_on
from ..reference.plants import BallParams, BallPlant

CONTACT_COLUMNS = ("t", "foot_y", "foot_vy", "F_g")
DROP_COLUMNS = ("t", "y")
MODEL_PARAMS = {MODEL_VISCOPLASTIC: ("k_g", "c_a", "n", "a", "beta"),
                MODEL_HUNT_CROSSLEY: ("k_g", "c_a", "n"),
                MODEL_KELVIN_VOIGT: ("k_g", "c_a")}
"""The parameters each model has (fitted unless fixed)."""
BOUNDS = {"k_g": (1e-3, 1e13), "c_a": (0.0, 50.0), "n": (0.5, 3.0), "a": (0.0, 50.0), "beta": (0.0, 50.0)}
UNITS = {"k_g": "N/m^n", "c_a": "s/m", "n": "1", "a": "1", "beta": "1", "y0": "m", "v0": "m/s"}
MIN_POINTS = 20
"""Fewest rows a data file must have."""
MIN_CONTACT_POINTS = 10
"""Fewest samples in contact (force above the noise) a fit needs."""
MAX_ROWS = 2_000_000
G = 9.81


class FitDataError(ValueError):
    """A data file that cannot be fitted: one line naming the file, the column and the value."""


class IdentifiabilityError(ValueError):
    """The data cannot determine what was asked: the message says what and what to fix."""


# --- data ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactData:
    """Measured contact samples (arrays of equal length, t strictly increasing)."""

    path: str
    t: np.ndarray
    foot_x: np.ndarray
    foot_y: np.ndarray
    foot_vy: np.ndarray
    F_g: np.ndarray
    has_x: bool = False


@dataclass(frozen=True)
class DropData:
    """A drop test: the contact point's height y (m) over time t (s)."""

    path: str
    t: np.ndarray
    y: np.ndarray


def read_data(path: str) -> ContactData | DropData:
    """The CSV at `path` in the contact form (t, foot_y, foot_vy, F_g[, foot_x]) or the
    drop-test form (t, y). FitDataError names the file, column, row and value of a problem."""
    if not os.path.isfile(path):
        raise FitDataError("%s: no such file" % path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise FitDataError("%s: cannot be read as CSV: %s" % (path, exc)) from None
    if not rows:
        raise FitDataError("%s: empty file, expected a header row with columns %s or %s"
                           % (path, ", ".join(CONTACT_COLUMNS), ", ".join(DROP_COLUMNS)))
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise FitDataError("%s: column %r appears twice in the header" % (path, dup))
    if "F_g" in header or "foot_y" in header or "y" not in header:
        wanted = CONTACT_COLUMNS
    else:
        wanted = DROP_COLUMNS
    missing = [c for c in wanted if c not in header]
    if missing:
        raise FitDataError("%s: missing column %r (the contact form needs %s; the drop-test form t, y); "
                           "header is %s" % (path, missing[0], ", ".join(CONTACT_COLUMNS), ",".join(header)))
    body = rows[1:]
    if len(body) > MAX_ROWS:
        raise FitDataError("%s: %d rows, at most %d allowed" % (path, len(body), MAX_ROWS))
    if len(body) < MIN_POINTS:
        raise FitDataError("%s: %d data rows, a fit needs at least %d" % (path, len(body), MIN_POINTS))
    cols = list(wanted) + (["foot_x"] if wanted == CONTACT_COLUMNS and "foot_x" in header else [])
    out = {}
    for c in cols:
        j = header.index(c)
        values = np.empty(len(body))
        for k, row in enumerate(body):
            cell = row[j].strip() if j < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                raise FitDataError("%s: column %r row %d: value %r is not a number" % (path, c, k + 2, cell)) from None
            if not math.isfinite(v):
                raise FitDataError("%s: column %r row %d: value %r is not finite" % (path, c, k + 2, cell))
            values[k] = v
        out[c] = values
    t = out["t"]
    bad = np.nonzero(np.diff(t) <= 0.0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise FitDataError("%s: column 't' row %d: value %r does not increase (previous %r)"
                           % (path, k + 2, float(t[k]), float(t[k - 1])))
    if wanted == DROP_COLUMNS:
        return DropData(path, t, out["y"])
    x = out.get("foot_x", np.zeros_like(t))
    return ContactData(path, t, x, out["foot_y"], out["foot_vy"], out["F_g"], "foot_x" in out)


def write_contact_csv(path: str, data: ContactData) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write("t,foot_x,foot_y,foot_vy,F_g\n")
        for row in zip(data.t, data.foot_x, data.foot_y, data.foot_vy, data.F_g):
            f.write("%.7f,%.6g,%.8g,%.7g,%.6g\n" % row)


def write_drop_csv(path: str, data: DropData) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write("t,y\n")
        for row in zip(data.t, data.y):
            f.write("%.7f,%.8g\n" % row)


# --- synthetic data ----------------------------------------------------------------------------
def synthetic_contact_data(params: TerrainParams, *, drops=((0.0, 0.05),) * 3, mass=1.0, dt=1e-4,
                           force_noise=0.0, position_noise=0.0, velocity_noise=0.0, seed=0,
                           path="synthetic") -> ContactData:
    """Contact samples made with the terrain kernel: a mass `mass` (kg) dropped from rest at
    each (x, height) of `drops` in turn (m; repeated drops at one x hit one spot, i = 1, 2, ...),
    bouncing until it is back above the surface and rising, sampled every dt (s).

    The motion is the reference engine's (exact events; the engine keeps its craters across
    drops); the force column is the kernel replayed along the sampled foot path (what the fit's
    model computes from noiseless data), then noise is added: Gaussian, standard deviations
    force_noise (N), position_noise (m) and velocity_noise (m/s)."""

    engine = ReferenceEngine(BallPlant(BallParams(m=mass, g=G)), params, max_step=1e-4)
    ts, xs, ys, vys = [], [], [], []
    t_off = 0.0
    for x, h in drops:
        r = engine.run([x, h, 0.0, 0.0], 10.0, stop=stop_on("end_of_restitution"))
        t_end = r.t[-1] + 0.004             # a little flight after the contact
        r2 = _continue(engine, r, t_end)
        t_all, z_all = r2
        grid = np.arange(0.0, t_all[-1], dt)
        y, vy = _hermite(t_all, z_all[:, 1], z_all[:, 3], grid)
        ts.append(grid + t_off)
        xs.append(np.full_like(grid, x))
        ys.append(y)
        vys.append(vy)
        t_off += grid[-1] + 0.5            # the mass is lifted back up between drops
    t, x, y, vy = (np.concatenate(a) for a in (ts, xs, ys, vys))
    F = replay(params, t, x, y, vy)
    rng = np.random.default_rng(seed)
    return ContactData(path, t, x, y + position_noise * rng.standard_normal(len(t)),
                       vy + velocity_noise * rng.standard_normal(len(t)),
                       F + force_noise * rng.standard_normal(len(t)), len(set(x.tolist())) > 1)


def synthetic_drop_data(params: TerrainParams, *, height=0.2, mass=1.0, t_end=0.8, dt=1e-4,
                        position_noise=0.0, seed=0, path="synthetic") -> DropData:
    """A drop test made with the terrain kernel: a mass released at rest from `height` m,
    bouncing on one spot until t_end s, its height sampled every dt s, plus Gaussian noise."""
    t, y = simulate_drop(params, mass, height, 0.0, np.arange(0.0, t_end, dt))
    rng = np.random.default_rng(seed)
    return DropData(path, t, y + position_noise * rng.standard_normal(len(t)))


def _continue(engine, result, t_end):
    """The samples of `result` plus a ballistic continuation to t_end (the mass is free)."""
    t, z = result.t, result.z
    if t_end <= t[-1]:
        return t, z
    tt = np.linspace(t[-1], t_end, 41)[1:]
    z0 = z[-1]
    dtt = tt - t[-1]
    extra = np.column_stack([z0[0] + z0[2] * dtt, z0[1] + z0[3] * dtt - 0.5 * G * dtt ** 2,
                             np.full_like(tt, z0[2]), z0[3] - G * dtt])
    return np.concatenate([t, tt]), np.vstack([z, extra])


def _hermite(t, y, v, grid):
    """Cubic Hermite interpolation of y (slope v) at `grid`, and its slope."""
    t = np.asarray(t)
    keep = np.concatenate([[True], np.diff(t) > 0])      # event rows repeat a time
    t, y, v = t[keep], np.asarray(y)[keep], np.asarray(v)[keep]
    k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
    h = t[k + 1] - t[k]
    s = (grid - t[k]) / h
    y0, y1, m0, m1 = y[k], y[k + 1], v[k] * h, v[k + 1] * h
    s2, s3 = s * s, s * s * s
    yy = (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * m1
    dy = ((6 * s2 - 6 * s) * y0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * y1 + (3 * s2 - 2 * s) * m1) / h
    return yy, dy


# --- models ------------------------------------------------------------------------------------
def replay(params: TerrainParams, t, x, foot_y, foot_vy) -> np.ndarray:
    """The kernel's force (N) along a measured foot path, one sample at a time, as the FMU."""
    terrain = Terrain(params)
    sample = terrain.sample
    return np.fromiter((sample(a, b, c, d).F for a, b, c, d in zip(t, x, foot_y, foot_vy)), float, len(t))


def simulate_drop(params: TerrainParams, mass: float, y0: float, v0: float, t_eval):
    """Height (m) at times t_eval (s, from 0) of a mass released at y0 (m) with vertical
    velocity v0 (m/s) onto the kernel, by the event-driven reference engine."""

    # long steps in flight are exact (the path is a parabola, which the cubic Hermite
    # interpolation below reproduces); the contact is resolved by the tolerance
    engine = ReferenceEngine(BallPlant(BallParams(m=mass, g=G)), params, max_step=1e-2, rtol=1e-10, atol=1e-13)
    r = engine.run([0.0, y0, 0.0, v0], float(t_eval[-1]) + 1e-9)
    if r.stopped_by == "solver":
        raise ArithmeticError(r.fall or "solver failed")
    y, _ = _hermite(r.t, r.z[:, 1], r.z[:, 3], np.asarray(t_eval))
    return np.asarray(t_eval), y


# --- the fit ----------------------------------------------------------------------------------
@dataclass
class FitResult:
    """A fit: values and standard errors by name (SI units), what was fixed, diagnostics."""

    form: str                         # "contact" or "drop"
    model: int
    values: dict                      # every terrain parameter of the model (fitted or fixed)
    stderr: dict                      # fitted ones only (Jacobian); nuisance y0, v0 included
    fixed: dict
    corr: dict                        # (name, name) -> correlation coefficient
    bootstrap_stderr: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    rms: float = math.nan             # residual RMS (N, or m for a drop)
    n_points: int = 0
    t: np.ndarray | None = None
    measured: np.ndarray | None = None
    predicted: np.ndarray | None = None
    depth: np.ndarray | None = None   # contact form: the measured depth of each residual sample
    source: str = ""
    mass: float | None = None

    @property
    def fitted(self) -> tuple:
        return tuple(k for k in self.stderr if k in MODEL_PARAMS[self.model])

    def terrain_params(self) -> TerrainParams:
        return terrain_params(self.model, self.values)

    def residuals(self) -> np.ndarray:
        return self.measured - self.predicted


def terrain_params(model: int, values: dict, footprint: float = 0.01) -> TerrainParams:
    kw = {k: float(v) for k, v in values.items() if k in MODEL_PARAMS[model]}
    if model == MODEL_KELVIN_VOIGT:
        kw["n"] = 1.0
    return TerrainParams(model=model, footprint=footprint, **kw)


def parse_fixes(items) -> dict:
    """`NAME=VALUE` strings (the CLI's --fix) as a dict; ValueError names a bad item."""
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in BOUNDS:
            raise ValueError("--fix %r: expected NAME=VALUE with NAME one of %s" % (item, ", ".join(BOUNDS)))
        try:
            v = float(value)
        except ValueError:
            raise ValueError("--fix %s=%r: the value is not a number" % (name, value)) from None
        if not math.isfinite(v):
            raise ValueError("--fix %s=%r: the value is not finite" % (name, value))
        out[name] = v
    return out


def count_instances(data: ContactData, footprint: float = 0.01, threshold: float | None = None) -> dict:
    """Impact instances per spot seen in the data, without a model: contacts are runs of
    samples with F_g above `threshold` (default: 5 noise levels, at least 2% of the peak), and a
    contact holds 1 + (the foot turning from rising back to sinking while in contact) instances.
    Gaps in the force shorter than 1 ms count as noise, not as a new contact. Returns
    {spot x (m): count}."""
    F = data.F_g
    thr = threshold if threshold is not None else _force_threshold(F)
    on = F > thr
    # noise makes the force flicker across the threshold at the edges of a contact: close gaps
    # shorter than 1 ms (5 samples at least), far shorter than any flight between contacts
    dt = float(np.median(np.diff(data.t))) if len(data.t) > 1 else 1.0
    gap = max(5, int(math.ceil(1e-3 / dt)))
    idx = np.nonzero(on)[0]
    for a, b in zip(idx[:-1], idx[1:]):
        if 1 < b - a <= gap and data.t[b] - data.t[a] <= gap * dt * 1.5:
            on[a:b] = True
    spots: dict = {}
    k, N = 0, len(F)
    while k < N:
        if not on[k]:
            k += 1
            continue
        j = k
        while j < N and on[j]:
            j += 1
        turns = 0
        rising = False
        for s in range(k, j):
            # hysteresis: a turn needs the velocity to be clearly of the new sign
            if not rising and data.foot_vy[s] > _velocity_noise(data):
                rising = True
            elif rising and -data.foot_vy[s] > _velocity_noise(data):
                rising = False
                turns += 1
        x = float(data.foot_x[k])
        key = next((sx for sx in spots if abs(sx - x) < footprint), x)
        spots[key] = spots.get(key, 0) + 1 + turns
        k = j
    return spots


def _force_threshold(F):
    noise = _noise_level(F)
    return max(5.0 * noise, 0.02 * float(np.max(F)))


def _noise_level(v):
    """Robust noise level of a signal from its second differences (MAD), in its units."""
    d2 = np.diff(v, 2)
    if len(d2) == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def _velocity_noise(data):
    cached = getattr(data, "_vnoise", None)
    if cached is None:
        cached = 3.0 * _noise_level(data.foot_vy)
        object.__setattr__(data, "_vnoise", cached)
    return cached


def contact_window(data: ContactData, margin: float = 0.002) -> np.ndarray:
    """Indices of the samples that matter: the foot below `margin` m above the surface or a
    force above the noise, with one sample on each side (the kernel needs the sample before a
    touchdown). Far-flight samples carry no information and are dropped (speed)."""
    near = (data.foot_y < margin) | (data.F_g > _force_threshold(data.F_g))
    near = near | np.roll(near, 1) | np.roll(near, -1)
    near[0] = True
    return np.nonzero(near)[0]


class _Problem:
    """The least-squares problem in internal coordinates: ln k_g, then the others as they are."""

    def __init__(self, model, names, fixed, residual_fn, nuisance=()):
        self.model, self.names, self.fixed, self.residual_fn = model, list(names), dict(fixed), residual_fn
        self.nuisance = list(nuisance)

    def values(self, theta) -> dict:
        v = dict(self.fixed)
        for name, th in zip(self.names + self.nuisance, theta):
            v[name] = math.exp(th) if name == "k_g" else float(th)
        return v

    def theta(self, values) -> np.ndarray:
        return np.array([math.log(values[n]) if n == "k_g" else values[n] for n in self.names + self.nuisance])

    def bounds(self, nuisance_bounds=()):
        lo = [math.log(BOUNDS[n][0]) if n == "k_g" else BOUNDS[n][0] for n in self.names]
        hi = [math.log(BOUNDS[n][1]) if n == "k_g" else BOUNDS[n][1] for n in self.names]
        for b in nuisance_bounds:
            lo.append(b[0])
            hi.append(b[1])
        return np.array(lo), np.array(hi)

    def __call__(self, theta):
        try:
            r = self.residual_fn(self.values(theta))
        except (TerrainParameterError, ArithmeticError):
            return np.full(self.n_res, 1e6)
        return np.where(np.isfinite(r), r, 1e6)


LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


def fit_contact(data: ContactData, model: int = MODEL_VISCOPLASTIC, fix: dict | None = None, *,
                loss: str = "linear", f_scale: float | None = None, bootstrap: int = 0,
                footprint: float = 0.01, seed: int = 0) -> FitResult:
    """Fit `model`'s parameters (all but those in `fix`) to contact-form data."""
    fix = _check_fix(model, fix)
    idx = contact_window(data)
    t, x, fy, fvy, F = data.t[idx], data.foot_x[idx], data.foot_y[idx], data.foot_vy[idx], data.F_g[idx]
    thr = _force_threshold(data.F_g)
    n_contact = int(np.sum(F > thr))
    if n_contact < MIN_CONTACT_POINTS:
        raise IdentifiabilityError(
            "%s: only %d samples with F_g above the noise (%.3g N); a fit needs at least %d in contact"
            % (data.path, n_contact, thr, MIN_CONTACT_POINTS))
    names = [n for n in MODEL_PARAMS[model] if n not in fix]
    notes = []
    if model == MODEL_VISCOPLASTIC and "a" in names and "beta" in names:
        spots = count_instances(data, footprint)
        most = max(spots.values()) if spots else 0
        if most < 2:
            raise IdentifiabilityError(
                "%s: one impact instance per spot (%d spots): a single impact cannot separate a from beta, only "
                "lambda_r^1 = 1 + a (1 - exp(-beta)) is determined; fix one (e.g. --fix beta=1) or measure repeated "
                "impacts on one spot" % (data.path, len(spots)))
        notes.append("%d impact instances on the busiest of %d spots" % (most, len(spots)))

    def residual(values):
        p = terrain_params(model, values, footprint)
        return replay(p, t, x, fy, fvy) - F

    start = _contact_start(model, t, fy, fvy, F, thr, fix)
    result = _solve(model, names, fix, residual, [start], loss, f_scale, nuisance=(),
                    noise=_noise_level(data.F_g) if loss == "linear" else None)
    result.update(form="contact", t=t, measured=F, depth=np.maximum(-fy, 0.0), source=data.path)
    res = _finish(model, names, fix, residual, result, loss, notes, bootstrap, seed,
                  refit=lambda fx: fit_contact(data, model, fx, loss=loss, f_scale=f_scale, bootstrap=bootstrap,
                                               footprint=footprint, seed=seed),
                  max_depth=float(np.max(-fy)))
    return res


def fit_drop(data: DropData, mass: float | None, model: int = MODEL_VISCOPLASTIC, fix: dict | None = None, *,
             loss: str = "linear", f_scale: float | None = None, bootstrap: int = 0, seed: int = 0) -> FitResult:
    """Fit `model`'s parameters to a drop test (heights only) through the dynamics of a mass
    `mass` (kg) on the kernel; the initial height y0 and velocity v0 are fitted too."""
    if mass is None:
        raise IdentifiabilityError(
            "%s: a drop test (heights only) determines the ground force per unit mass: k_g/m, not k_g; give the "
            "falling mass (--mass KG)" % data.path)
    if not (math.isfinite(mass) and mass > 0):
        raise ValueError("--mass = %r: must be a positive number of kg" % (mass,))
    fix = _check_fix(model, fix)
    t, y = data.t - data.t[0], data.y
    below = y < 0.0
    if np.sum(below) < MIN_CONTACT_POINTS:
        raise IdentifiabilityError("%s: only %d samples below the surface (y < 0); a fit needs at least %d in contact"
                                   % (data.path, int(np.sum(below)), MIN_CONTACT_POINTS))
    first = int(np.argmax(below))
    if first < 3:
        raise IdentifiabilityError("%s: the data start in contact; a drop test starts in flight above the surface"
                                   % data.path)
    # ballistic start: y = y0 + v0 t - g t^2 / 2 over the flight before the first contact
    tf, yf = t[:first], y[:first]
    A = np.column_stack([np.ones_like(tf), tf])
    y0, v0 = np.linalg.lstsq(A, yf + 0.5 * G * tf ** 2, rcond=None)[0]
    names = [n for n in MODEL_PARAMS[model] if n not in fix]
    n_bounces = int(np.sum(np.diff(below.astype(int)) == 1)) + (1 if below[0] else 0)
    notes = ["%d contacts in the record" % n_bounces]
    if model == MODEL_VISCOPLASTIC and "a" in names and "beta" in names and n_bounces < 2:
        raise IdentifiabilityError(
            "%s: one contact in the drop record: a single impact cannot separate a from beta, only "
            "lambda_r^1 = 1 + a (1 - exp(-beta)) is determined; fix one (e.g. --fix beta=1) or record the "
            "bounces" % data.path)

    def residual(values):
        p = terrain_params(model, values)
        return simulate_drop(p, mass, values["y0"], values["v0"], t)[1] - y

    # start: the contact force from the data's own accelerations at the deepest sample
    start = _drop_start(model, t, y, mass, fix)
    start.update(y0=float(y0), v0=float(v0))
    result = _solve(model, names, fix, residual, [start], loss, f_scale, nuisance=("y0", "v0"),
                    nuisance_bounds=((y0 - 0.01, y0 + 0.01), (v0 - 1.0, v0 + 1.0)), multistart=False,
                    diff_step=1e-5)
    result.update(form="drop", t=data.t, measured=y, source=data.path, mass=mass)
    return _finish(model, names, fix, residual, result, loss, notes, bootstrap, seed,
                   refit=lambda fx: fit_drop(data, mass, model, fx, loss=loss, f_scale=f_scale,
                                             bootstrap=bootstrap, seed=seed),
                   max_depth=float(np.max(-y)))


def _check_fix(model, fix):
    fix = dict(fix or {})
    for name, v in fix.items():
        if name not in MODEL_PARAMS[model] and not (name == "n" and model == MODEL_KELVIN_VOIGT):
            raise ValueError("--fix %s: model %d (%s) has no parameter %s (it has %s)"
                             % (name, model, MODELS[model], name, ", ".join(MODEL_PARAMS[model])))
        lo, hi = BOUNDS[name]
        if not lo <= v <= hi:
            raise ValueError("--fix %s=%r: outside [%g, %g]" % (name, v, lo, hi))
    if model == MODEL_KELVIN_VOIGT and fix.pop("n", 1.0) != 1.0:
        raise ValueError("--fix n: the Kelvin-Voigt model (2) is linear, n = 1")
    return fix


def _contact_start(model, t, fy, fvy, F, thr, fix):
    """Starting values from the data: Hunt-Crossley on the first compression (fresh ground,
    y_e = 0, so every model agrees there), by linear least squares in logs; KV linear."""
    y, yd = -fy, -fvy
    on = F > thr
    first_end = int(np.argmax(on)) + int(np.argmax(~on[int(np.argmax(on)):])) if np.any(~on[int(np.argmax(on)):]) \
        else len(F)
    sel = np.arange(len(F)) < first_end
    comp = on & sel & (yd > 0) & (y > 0)
    if model == MODEL_KELVIN_VOIGT:
        m = on & (y > 0)
        A = np.column_stack([y[m], yd[m]])
        (k, c), *_ = np.linalg.lstsq(A, F[m], rcond=None)
        k = max(float(k), 1.0)
        c = max(float(c), 0.0)
        return {"k_g": fix.get("k_g", k), "c_a": fix.get("c_a", c / (1.5 * k))}
    if np.sum(comp) < 3:
        comp = on & (y > 0)
    n0 = fix.get("n", 1.5)
    ly, lF = np.log(y[comp]), np.log(F[comp])
    if "n" in fix:
        lk = float(np.median(lF - n0 * ly))
    else:
        A = np.column_stack([np.ones_like(ly), ly])
        lk, n0 = np.linalg.lstsq(A, lF, rcond=None)[0]
        n0 = float(min(max(n0, 0.8), 2.5))
        lk = float(np.median(lF - n0 * ly))
    k0 = math.exp(lk)
    # damping: the force with and without y_dot at equal depth, F = (k + b y_dot) y^n
    resid = F[comp] / (k0 * y[comp] ** n0) - 1.0
    ydc = yd[comp]
    c0 = float(np.sum(resid * ydc) / np.sum(ydc * ydc)) / 1.5 if np.sum(ydc * ydc) > 0 else 0.2
    c0 = min(max(c0, 0.0), 5.0)
    # the fitted spring now overstates k by the damping share; refit k with the damping in
    lk = float(np.median(lF - n0 * ly - np.log1p(np.maximum(1.5 * c0 * ydc, -0.9))))
    start = {"k_g": math.exp(lk), "c_a": c0, "n": n0, "a": 0.5, "beta": 1.0}
    start.update(fix)
    return start


def _drop_start(model, t, y, mass, fix):
    """Starting values from a drop record: the deepest sample's depth and the impact speed
    give k_g from the undamped energy balance m v^2/2 ~ k y_max^(n+1)/(n+1)."""
    k = int(np.argmax(-y))
    y_max = max(float(-y[k]), 1e-6)
    first = int(np.argmax(y < 0.0))
    v_in = abs((y[first] - y[first - 2]) / (t[first] - t[first - 2]))
    n0 = 1.0 if model == MODEL_KELVIN_VOIGT else fix.get("n", 1.5)
    k0 = 0.5 * mass * v_in ** 2 * (n0 + 1) / y_max ** (n0 + 1)
    start = {"k_g": k0, "c_a": 0.2 if model != MODEL_KELVIN_VOIGT else 0.002, "n": n0, "a": 0.5, "beta": 1.0}
    start.update(fix)
    return start


def _solve(model, names, fix, residual_fn, starts, loss, f_scale, nuisance=(), nuisance_bounds=(),
           noise=None, multistart=True, diff_step=1e-6):
    """least_squares from the start (and, for a and beta, from a few more: the lambda curve has
    local minima) until one reaches the noise level `noise` (RMS); the best is kept."""
    if loss not in LOSSES:
        raise ValueError("--loss %r: must be one of %s" % (loss, ", ".join(LOSSES)))
    prob = _Problem(model, names, fix, residual_fn, nuisance)
    r0 = residual_fn({**starts[0]})
    prob.n_res = len(r0)
    lo, hi = prob.bounds(nuisance_bounds)
    best = None
    extra = []
    if multistart and model == MODEL_VISCOPLASTIC and "a" in names:
        for a0, b0 in ((0.5, 1.0), (2.0, 0.5), (1.0, 3.0)):
            s = dict(starts[0])
            s["a"] = a0
            if "beta" in names:
                s["beta"] = b0
            extra.append(s)
    for start in (extra or starts):
        th0 = np.clip(prob.theta(start), lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
        scale = f_scale
        if loss != "linear" and scale is None:
            pre = least_squares(prob, th0, bounds=(lo, hi), x_scale="jac", diff_step=diff_step)
            scale = max(1.4826 * float(np.median(np.abs(pre.fun))), 1e-12)
            th0 = pre.x
        sol = least_squares(prob, th0, bounds=(lo, hi), x_scale="jac", diff_step=diff_step, loss=loss,
                            f_scale=scale or 1.0, max_nfev=400)
        if best is None or sol.cost < best[0].cost:
            best = (sol, scale)
        if noise is not None and math.sqrt(np.mean(sol.fun ** 2)) <= 1.1 * noise:
            break
    sol, scale = best
    return {"prob": prob, "sol": sol, "f_scale": scale, "diff_step": diff_step}


def _weights(r, loss, f_scale):
    if loss == "linear" or not f_scale:
        return np.ones_like(r)
    z = (r / f_scale) ** 2
    return {"soft_l1": lambda: 1.0 / np.sqrt(1.0 + z), "huber": lambda: np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(z)),
            "cauchy": lambda: 1.0 / (1.0 + z), "arctan": lambda: 1.0 / (1.0 + z * z)}[loss]()


def _jacobian(prob, theta, r0, rel=1e-5):
    """Central differences of the residuals in internal coordinates."""
    J = np.empty((len(r0), len(theta)))
    for j in range(len(theta)):
        h = rel * max(1.0, abs(theta[j]))
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        J[:, j] = (prob(tp) - prob(tm)) / (2 * h)
    return J


def _finish(model, names, fix, residual_fn, solved, loss, notes, bootstrap, seed, refit, max_depth):
    prob, sol, f_scale = solved["prob"], solved["sol"], solved["f_scale"]
    theta = sol.x
    values = prob.values(theta)
    r = prob(theta)
    all_names = prob.names + prob.nuisance
    J = _jacobian(prob, theta, r, rel=10.0 * solved["diff_step"])
    w = _weights(r, loss, f_scale)
    dof = max(len(r) - len(theta), 1)
    s2 = float(np.sum(w * r * r) / dof)
    JW = J * np.sqrt(w)[:, None]
    # rank: singular values of the Jacobian with columns scaled to unit norm
    norms = np.linalg.norm(JW, axis=0)
    dead = [n for n, nv in zip(all_names, norms) if not nv > 0.0]
    if dead:
        raise IdentifiabilityError(_dead_message(dead[0], values, model, solved))
    U, S, Vt = np.linalg.svd(JW / norms, full_matrices=False)
    no_hardening = model == MODEL_VISCOPLASTIC and "a" in prob.names and "beta" in prob.names
    if no_hardening and S[-1] < 1e-7 * S[0] and values["a"] < 0.05:
        return _refit_without_hardening(refit, fix, values["a"], None)
    if S[-1] < 1e-7 * S[0]:
        v = Vt[-1]
        combo = " and ".join(n for n, c in zip(all_names, v) if abs(c) > 0.2)
        raise IdentifiabilityError("%s: the data do not determine %s separately (the fit's Jacobian is rank "
                                   "deficient along them); fix one of them with --fix"
                                   % (solved.get("source", "data"), combo))
    cov = s2 * np.linalg.inv(JW.T @ JW)
    se_th = np.sqrt(np.diag(cov))
    stderr, corr = {}, {}
    for j, n in enumerate(all_names):
        stderr[n] = values[n] * se_th[j] if n == "k_g" else se_th[j]
        for k, m in enumerate(all_names):
            corr[(n, m)] = cov[j, k] / (se_th[j] * se_th[k])
    warnings = []
    # a consistent with 0: beta has no effect; refit without it
    if no_hardening and values["a"] < 2.0 * stderr["a"] + 1e-6:
        return _refit_without_hardening(refit, fix, values["a"], stderr["a"])
    src = solved.get("source", "data")
    if "k_g" in stderr and se_th[all_names.index("k_g")] > math.log(2.0):
        raise IdentifiabilityError(
            "k_g = %.3g is undetermined (1-sigma factor %.2g): %s, over depths up to %.3g mm; fix n "
            "(e.g. --fix n=1.5) for a meaningful k_g" % (values["k_g"], math.exp(se_th[all_names.index("k_g")]),
                                                        _tradeoff_phrase(corr), max_depth * 1e3))
    if "n" in stderr and stderr["n"] > 0.25:
        raise IdentifiabilityError(
            "n = %.3g +- %.2g is undetermined: %s, over depths up to %.3g mm; fix n (e.g. --fix n=1.5)"
            % (values["n"], stderr["n"], _tradeoff_phrase(corr), max_depth * 1e3))
    if "n" in stderr and "k_g" in stderr and abs(corr[("k_g", "n")]) > 0.99 \
            and (stderr["n"] > 0.05 or se_th[all_names.index("k_g")] > 0.2):
        warnings.append("n and k_g trade off (correlation %.3f): their errors are large together but k_g y^n is "
                        "well determined at the depths in the data" % corr[("k_g", "n")])
    for n in ("c_a", "beta", "a"):
        if n in stderr and stderr[n] > 0.5 * abs(values[n]) and values[n] > 0:
            warnings.append("%s = %.3g +- %.2g is poorly determined%s" % (
                n, values[n], stderr[n], " (more repeated impacts on one spot would pin it)" if n == "beta" else ""))
    boot = {}
    if bootstrap:
        boot = _bootstrap(prob, sol, r, loss, f_scale, bootstrap, seed)
    return FitResult(
        form=solved["form"], model=model,
        values={k: values[k] for k in MODEL_PARAMS[model] if k in values} | {k: values[k] for k in prob.nuisance},
        stderr=stderr, fixed=dict(fix), corr=corr, bootstrap_stderr=boot, warnings=warnings, notes=list(notes),
        rms=float(np.sqrt(np.mean(r * r))), n_points=len(r), t=solved["t"], measured=solved["measured"],
        predicted=solved["measured"] + r, depth=solved.get("depth"), source=src, mass=solved.get("mass"))


def _refit_without_hardening(refit, fix, a, se):
    res = refit({**fix, "a": 0.0, "beta": fix.get("beta", 1.0)})
    res.fixed.pop("beta", None)
    res.values.pop("beta", None)
    res.notes.insert(0, "a = %.3g%s is consistent with 0 (no permanent deformation): refitted with a = 0; beta then "
                     "has no effect and is not reported (the ground is Hunt-Crossley, model 1)"
                     % (a, "" if se is None else " +- %.2g" % se))
    return res


def _tradeoff_phrase(corr):
    c = corr.get(("k_g", "n"))
    return "n and k_g trade off (correlation %.3f)" % c if c is not None else "the force scale is fixed but not k_g"


def _dead_message(name, values, model, solved):
    if name == "beta":
        return ("beta has no effect on these data (a = %.3g): fix beta or a (the ground shows no hardening)"
                % values.get("a", 0.0))
    return "%s has no effect on these data; fix it with --fix %s=VALUE" % (name, name)


def _bootstrap(prob, sol, r, loss, f_scale, count, seed):
    """Residual bootstrap: refit to the fitted curve plus resampled residuals; standard
    deviations of the refitted values."""
    rng = np.random.default_rng(seed)
    fitted_minus_data = r                      # model - data at the solution
    lo, hi = prob.bounds(((-math.inf, math.inf),) * len(prob.nuisance))
    samples = []
    for _ in range(int(count)):
        shuffled = rng.choice(fitted_minus_data, size=len(r), replace=True)
        # new data = model(theta_hat) - shuffled residual; residual_b(theta) = model(theta) - new data
        #          = base(theta) + data - model(theta_hat) + shuffled = base(theta) - r_hat + shuffled
        shift = -fitted_minus_data + shuffled

        def res_b(theta, shift=shift):
            return prob(theta) + shift
        s = least_squares(res_b, sol.x, bounds=(lo, hi), x_scale="jac", diff_step=1e-6, loss=loss,
                          f_scale=f_scale or 1.0, max_nfev=200)
        samples.append(prob.values(s.x))
    names = prob.names + prob.nuisance
    return {n: float(np.std([smp[n] for smp in samples], ddof=1)) for n in names} if len(samples) > 1 else {}


# --- output ----------------------------------------------------------------------------------
def toml_block(res: FitResult) -> str:
    """A `[terrain]` table for a scenario, with the fit's uncertainties as comments."""
    lines = ["# fitted by `hopper fit-terrain %s` (%s form, model %d: %s), %d points, residual RMS %.4g %s"
             % (os.path.basename(res.source), res.form, res.model, MODELS[res.model], res.n_points, res.rms,
                "N" if res.form == "contact" else "m")]
    for w in res.warnings:
        lines.append("# warning: %s" % w)
    for note in res.notes:
        lines.append("# note: %s" % note)
    lines.append("[terrain]")
    lines.append("model = %d" % res.model)
    for name in MODEL_PARAMS[res.model]:
        if name not in res.values:
            continue
        v = res.values[name]
        unit = "N/m" if (name == "k_g" and res.model == MODEL_KELVIN_VOIGT) else \
            ("s" if name == "c_a" and res.model == MODEL_KELVIN_VOIGT else UNITS[name])
        if name == "k_g" and res.model != MODEL_KELVIN_VOIGT:
            unit = "N/m^n"
        if name in res.stderr:
            comment = "+- %.2g (1 sigma, Jacobian)" % res.stderr[name]
            if name in res.bootstrap_stderr:
                comment += ", +- %.2g (bootstrap)" % res.bootstrap_stderr[name]
        else:
            comment = "fixed"
        lines.append("%s = %s   # %s, %s" % (name.ljust(4), _num(v), unit, comment))
    if res.model == MODEL_KELVIN_VOIGT:
        lines.append("n    = 1.0   # Kelvin-Voigt is linear")
    return "\n".join(lines) + "\n"


def _num(v):
    s = "%.6g" % v
    return s if any(c in s for c in ".e") else s + ".0"


def summary(res: FitResult) -> str:
    """A table of the fit for the terminal."""
    rows = ["%s fit, model %d (%s): %d points, residual RMS %.4g %s"
            % (res.form, res.model, MODELS[res.model], res.n_points, res.rms, "N" if res.form == "contact" else "m")]
    rows.append("  %-6s %14s %12s %12s" % ("name", "value", "stderr", "bootstrap"))
    for name, v in res.values.items():
        se = res.stderr.get(name)
        bs = res.bootstrap_stderr.get(name)
        rows.append("  %-6s %14.6g %12s %12s" % (name, v, "fixed" if se is None else "%.3g" % se,
                                                  "" if bs is None else "%.3g" % bs))
    fitted = [n for n in res.stderr]
    if len(fitted) > 1:
        rows.append("  correlations: " + ", ".join("%s/%s %.3f" % (a, b, res.corr[(a, b)])
                                                   for i, a in enumerate(fitted) for b in fitted[i + 1:]))
    rows += ["  warning: %s" % w for w in res.warnings]
    rows += ["  note: %s" % n for n in res.notes]
    return "\n".join(rows)


def plot_fit(res: FitResult, path: str) -> str:
    """Measured and fitted signal over time, the residuals, and (contact form) force against
    depth."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    contact = res.form == "contact"
    fig, axes = plt.subplots(1, 3 if contact else 2, figsize=(15 if contact else 11, 4.2))
    unit, scale = ("N", 1.0) if contact else ("mm", 1e3)
    label = "F_g" if contact else "height y"
    t = res.t
    # time axis: contact samples are far apart in time; plot against sample index instead
    ax = axes[0]
    xs = np.arange(len(t)) if contact else t
    ax.plot(xs, res.measured * scale, ".", ms=2, color="0.5", label="measured")
    ax.plot(xs, res.predicted * scale, "-", lw=1, color="C3", label="fitted, model %d" % res.model)
    ax.set_xlabel("sample in contact window" if contact else "t [s]")
    ax.set_ylabel("%s [%s]" % (label, unit))
    ax.legend(loc="best", fontsize=8)
    ax.set_title("%s: %s" % (os.path.basename(res.source), MODELS[res.model]))
    ax = axes[1]
    ax.plot(xs, res.residuals() * scale, ".", ms=2, color="C0")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel(axes[0].get_xlabel())
    ax.set_ylabel("residual measured - fitted [%s]" % unit)
    ax.set_title("residual RMS %.3g %s" % (res.rms * scale, unit))
    if contact:
        ax = axes[2]
        ax.plot(res.depth * 1e3, res.measured, ".", ms=2, color="0.5", label="measured")
        ax.plot(res.depth * 1e3, res.predicted, "-", lw=0.8, color="C3", label="fitted")
        ax.set_xlabel("depth -foot_y [mm]")
        ax.set_ylabel("F_g [N]")
        ax.legend(loc="best", fontsize=8)
        txt = "\n".join("%s = %.4g%s" % (n, v, "" if n not in res.stderr else " ± %.2g" % res.stderr[n])
                        for n, v in res.values.items())
        ax.text(0.02, 0.98, txt, transform=ax.transAxes, va="top", fontsize=8, family="monospace")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_models(results: list, path: str, title: str = "") -> str:
    """Several models fitted to the same contact data: force against depth and the residuals."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    base = results[0]
    axes[0].plot(base.depth * 1e3, base.measured, ".", ms=2.5, color="0.6", label="measured")
    for k, res in enumerate(results):
        axes[0].plot(res.depth * 1e3, res.predicted, "-", lw=1.0, color="C%d" % (k + 1),
                     label="%d %s (RMS %.3g N)" % (res.model, MODELS[res.model], res.rms))
        axes[1].plot(np.arange(len(res.t)), res.residuals(), ".", ms=2, color="C%d" % (k + 1),
                     label=MODELS[res.model])
    axes[0].set_xlabel("depth -foot_y [mm]")
    axes[0].set_ylabel("F_g [N]")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title or "each model fitted to the same data")
    axes[1].axhline(0.0, color="k", lw=0.5)
    axes[1].set_xlabel("sample in contact window")
    axes[1].set_ylabel("residual measured - fitted [N]")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

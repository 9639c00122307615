"""`hopper fit-terrain` and `hopper hertz`: terrain parameters from data and from materials."""
from __future__ import annotations

import argparse
import math
import os
import sys

FIT_HELP = """\
Fit the terrain's parameters to measured contact data by least squares (the terrain kernel
replayed along the measured foot path), with standard errors from the Jacobian (and, with
--bootstrap N, from N residual-bootstrap refits), a residual plot and a [terrain] TOML block
for a scenario.

DATA.csv, contact form: columns t [s], foot_y [m] (surface at 0, up positive), foot_vy [m/s],
F_g [N], optionally foot_x [m] for several spots; the names and conventions of the terrain
FMU's inputs and output. Repeated impacts on one spot make a and beta identifiable.
Drop-test form: columns t [s], y [m] only (the falling mass's contact point), fitted through
the dynamics of a mass --mass KG (required: heights give the force per unit mass only).

Models (--model): 0 viscoplastic k_g, c_a, n, a, beta (default); 1 Hunt-Crossley k_g, c_a, n;
2 Kelvin-Voigt k_g [N/m], c_a (n = 1); all to compare each model on the same data.
What the data cannot determine is refused with the reason (exit code 3): a and beta from one
impact per spot, k_g and n from shallow impacts (fix n), k_g from a drop without --mass.
Bad files are exit code 2."""

HERTZ_HELP = """\
The equivalent stiffness k_g [N/m^1.5] of a spherical foot of radius R on a flat (or curved)
ground by Hertz theory: k_g = 4/3 E* sqrt(R), 1/E* = (1 - nu_f^2)/E_f + (1 - nu_g^2)/E_g.
With --paper: whether the paper's example (rubber E = 50 MPa on granite E = 50 GPa gives
k_g ~ 327,000) can be reproduced, and what foot size each reading of it needs."""


def add_commands(subparsers) -> None:
    """Register `fit-terrain` and `hertz` on the `hopper` subparsers."""
    fit = subparsers.add_parser("fit-terrain", help="fit terrain parameters (k_g, c_a, n, a, beta) to measured "
                                "contact data", description=FIT_HELP,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    fit.add_argument("data", metavar="DATA.csv", help="contact-form or drop-test CSV (see above)")
    fit.add_argument("--model", default="0", choices=("0", "1", "2", "all"),
                     help="contact model to fit: 0 viscoplastic (default), 1 Hunt-Crossley, 2 Kelvin-Voigt, "
                     "all: each of them, with a comparison plot")
    fit.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                     help="hold a parameter at a value instead of fitting it (repeatable), e.g. --fix n=1.5")
    fit.add_argument("--out", default=None, metavar="fit.toml",
                     help="write the [terrain] block here (default: print it only); the plot goes beside it")
    fit.add_argument("--plot", default=None, metavar="PNG",
                     help="residual plot (default: beside --out, or DATA_fit.png beside the data)")
    fit.add_argument("--loss", default="linear", choices=("linear", "soft_l1", "huber", "cauchy", "arctan"),
                     help="least-squares loss; the robust ones down-weight outliers (default: linear)")
    fit.add_argument("--f-scale", type=float, default=None,
                     help="residual scale of a robust loss, in N or m (default: from the residuals' MAD)")
    fit.add_argument("--bootstrap", type=int, default=0, metavar="N",
                     help="also estimate the uncertainties from N residual-bootstrap refits (default 0: off)")
    fit.add_argument("--mass", type=float, default=None, metavar="KG",
                     help="the falling mass of a drop test, kg (required for the drop-test form)")
    fit.add_argument("--footprint", type=float, default=0.01, metavar="M",
                     help="touchdowns closer than this share a spot (contact form with foot_x), m (default 0.01)")
    fit.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    fit.set_defaults(func=_fit)

    hz = subparsers.add_parser("hertz", help="equivalent terrain stiffness k_g from materials (Hertz theory)",
                               description=HERTZ_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    hz.add_argument("--E-foot", type=float, default=50e6, help="Young's modulus of the foot, Pa (default 50e6, rubber)")
    hz.add_argument("--nu-foot", type=float, default=0.5, help="Poisson ratio of the foot (default 0.5)")
    hz.add_argument("--E-ground", type=float, default=50e9,
                    help="Young's modulus of the ground, Pa (default 50e9, granite)")
    hz.add_argument("--nu-ground", type=float, default=0.25, help="Poisson ratio of the ground (default 0.25)")
    hz.add_argument("--radius", type=float, default=0.02, help="foot radius, m (default 0.02)")
    hz.add_argument("--radius-ground", type=float, default=math.inf,
                    help="radius of curvature of the ground, m (default inf: flat)")
    hz.add_argument("--paper", action="store_true", help="check the paper's example (327,000) instead")
    hz.set_defaults(func=_hertz)


def _err(message, code=2) -> int:
    print("error: %s" % message, file=sys.stderr)
    return code


def _fit(args) -> int:
    from ..studies import terrain_fit as tf

    try:
        fixes = tf.parse_fixes(args.fix)
        data = tf.read_data(args.data)
    except (tf.FitDataError, ValueError) as exc:
        return _err(exc)
    if args.bootstrap < 0:
        return _err("--bootstrap = %d: must be >= 0" % args.bootstrap)
    if not (math.isfinite(args.footprint) and args.footprint > 0):
        return _err("--footprint = %r: must be a positive number of m" % args.footprint)
    models = (0, 1, 2) if args.model == "all" else (int(args.model),)
    results = []
    for model in models:
        # with --model all, a fix applies to the models that have that parameter
        fx = {k: v for k, v in fixes.items() if k in tf.MODEL_PARAMS[model]} if len(models) > 1 else fixes
        try:
            if isinstance(data, tf.DropData):
                res = tf.fit_drop(data, args.mass, model, fx, loss=args.loss, f_scale=args.f_scale,
                                  bootstrap=args.bootstrap, seed=args.seed)
            else:
                res = tf.fit_contact(data, model, fx, loss=args.loss, f_scale=args.f_scale,
                                     bootstrap=args.bootstrap, footprint=args.footprint, seed=args.seed)
        except tf.IdentifiabilityError as exc:
            return _err("%s: cannot fit model %d: %s" % (args.data, model, exc), code=3)
        except ValueError as exc:
            return _err(exc)
        results.append(res)
        print(tf.summary(res), file=sys.stderr)
    base = os.path.splitext(args.out or args.data)[0]
    plot = args.plot or (base + ("_fit.png" if not args.out else ".png"))
    blocks = "\n".join(tf.toml_block(r) for r in results)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(blocks if len(results) == 1 else "# one block per model: keep one\n" + blocks)
    tf.plot_fit(results[0], plot)
    written = [plot]
    if len(results) > 1 and isinstance(data, tf.ContactData):
        cmp_plot = os.path.splitext(plot)[0] + "_models.png"
        tf.plot_models(results, cmp_plot)
        written.append(cmp_plot)
    print(blocks, end="")
    print("wrote %s" % ", ".join(([args.out] if args.out else []) + written), file=sys.stderr)
    return 0


def _hertz(args) -> int:
    from ..studies import hertz

    if args.paper:
        print(hertz.paper_report(args.nu_ground))
        return 0
    try:
        Es = hertz.effective_modulus(args.E_foot, args.nu_foot, args.E_ground, args.nu_ground)
        R = hertz.effective_radius(args.radius, args.radius_ground)
        k = hertz.hertz_k_g(args.E_foot, args.nu_foot, args.E_ground, args.nu_ground, args.radius, args.radius_ground)
    except hertz.HertzInputError as exc:
        return _err(exc)
    print("E* = %.6g Pa, R = %.6g m: k_g = 4/3 E* sqrt(R) = %.6g N/m^1.5" % (Es, R, k))
    print("[terrain]\nk_g = %.6g   # N/m^1.5, Hertz: E_foot %g Pa, nu %g; E_ground %g Pa, nu %g; R %g m\nn = 1.5"
          % (k, args.E_foot, args.nu_foot, args.E_ground, args.nu_ground, R))
    return 0

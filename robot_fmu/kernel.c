/* The robot's RK4 substeps in C: robot_fmu/stepper.py `_substeps` written out operation for
 * operation, in the same order, so that it gives the same numbers (IEEE double, no fused
 * multiply-add, libm's sqrt, pow and atan2 as Python's math module calls them; tested bit for
 * bit against the Python). The robot FMU loads it with ctypes when the build shipped it for
 * the platform, and runs the Python otherwise; a step whose result is not finite is run again
 * in Python, which raises where Python arithmetic raises (division by zero, overflow).
 *
 * io (in and out): x, y, vx, vy, xf, yf, vxf, vyf, held, E_impact, E_damp, E_act, W_ground, L2,
 *   y_ref, K (the spring active at the end with the terrain's law), E_law (the law's damping)
 * par: M, m, L, k, b, g, tau_max, F_stick, F0, dF_dy, dF_dvy, yf0, vyf0, kind, B, n_law,
 *   linear, tau (held, or tau0 of the linear law), dtau_dgamma, dtau_dgamma_dot, gamma0,
 *   gamma_dot0, stop (1: stop before the substep that ends with the foot below stop_below; 2:
 *   before the one that ends with the foot rising and the law's force below stop_below, N), stop_below,
 *   has_turns (1: record turns), mark (1: mark the body's apex)
 * table: n_table pairs (stiffness_r, ratio); turns: room for max_turns heights, *n_turns in and
 *   out (the turns recorded before and after).
 * With mark, io[17..19] out: the index of the first substep (kept) that ends with the body's vy
 *   at or below 0 from above it (-1: none), vy before and after it.
 * Returns the substeps done (n_sub unless a stop stopped them), or -1 when a number of io
 * is not finite at the end (the Python then runs the step: where it raises, this cannot).
 */
#include <math.h>

#define RATES(X, Y, VX, VY, XF, YF, VXF, VYF, R) rates(X, Y, VX, VY, XF, YF, VXF, VYF, &c, R)

typedef struct {
    double M, m, L, k, b, g, tau_max, F0, dF_dy, dF_dvy, yf0, vyf0, B, n_law;
    double tau0, dtau_dgamma, dtau_dgamma_dot, gamma0, gamma_dot0, y_ref, K;
    int kind, linear, held;
} consts;

static void rates(double x, double y, double vx, double vy, double xf, double yf, double vxf, double vyf,
                  const consts *c, double *r)
{
    double dx = xf - x, dy = yf - y, dvx = vxf - vx, dvy = vyf - vy;
    double l2 = dx * dx + dy * dy;
    double l = sqrt(l2);
    double s = dx / l, co = -dy / l;
    double l_dot = (dx * dvx + dy * dvy) / l;
    double gamma_dot = (-dy * dvx + dx * dvy) / l2;
    double tau, F, D, F_s, t_l, fx, fy, dxf, axf;
    if (c->linear) {
        tau = c->tau0 + c->dtau_dgamma * (atan2(dx, -dy) - c->gamma0) + c->dtau_dgamma_dot * (gamma_dot - c->gamma_dot0);
        if (tau < -c->tau_max)
            tau = -c->tau_max;
        else if (tau > c->tau_max)
            tau = c->tau_max;
    } else {
        tau = c->tau0;
    }
    F_s = c->k * (c->L - l) - c->b * l_dot;
    t_l = tau / l;
    fx = F_s * s + t_l * co;
    fy = -F_s * co + t_l * s;
    D = 0.0;   /* the law's damping power: stepper.law_dissipation, on the same d^n as the force */
    if (c->kind == 0) {
        F = c->F0 + c->dF_dy * (yf - c->yf0) + c->dF_dvy * (vyf - c->vyf0);
    } else if (yf < c->y_ref) {
        double dn = pow(c->y_ref - yf, c->n_law);
        if (c->kind == 2) {
            F = c->K * dn - c->B * vyf;
            D = F <= 0.0 ? c->K * dn * vyf : c->B * vyf * vyf;
        } else {
            double bracket = c->K - c->B * vyf;
            F = bracket > 0.0 ? bracket * dn : 0.0;
            D = bracket <= 0.0 ? c->K * dn * vyf : c->B * vyf * vyf * dn;
        }
    } else {
        F = 0.0;
    }
    if (!(F > 0.0))
        F = 0.0;
    if (c->held) {
        dxf = 0.0;
        axf = 0.0;
    } else {
        dxf = vxf;
        axf = fx / c->m;
    }
    r[0] = vx;
    r[1] = vy;
    r[2] = -fx / c->M;
    r[3] = -fy / c->M - c->g;
    r[4] = dxf;
    r[5] = vyf;
    r[6] = axf;
    r[7] = (fy + F) / c->m - c->g;
    r[8] = c->b * l_dot * l_dot;
    r[9] = tau * gamma_dot;
    r[10] = F * vyf;
    r[11] = l_dot * l_dot;
    r[12] = D;
}

static double law_force(double yf, double vyf, const consts *c)
{
    double d = c->y_ref - yf, F;
    if (!(d > 0.0))
        return 0.0;
    if (c->kind == 2) {
        F = c->K * pow(d, c->n_law) - c->B * vyf;
    } else {
        double bracket = c->K - c->B * vyf;
        F = bracket > 0.0 ? bracket * pow(d, c->n_law) : 0.0;
    }
    return F > 0.0 ? F : 0.0;
}

static double turn_height(double yf0, double vyf0, double yf1, double vyf1, double dt)
{
    double s, out;
    if (!(vyf0 < 0.0))
        return yf0;
    s = -vyf0 * dt / (vyf1 - vyf0);
    out = yf0 + 0.5 * vyf0 * s;   /* min(out, yf0, yf1) as Python's min takes it */
    if (yf0 < out)
        out = yf0;
    if (yf1 < out)
        out = yf1;
    return out;
}

#if defined(_WIN32)
__declspec(dllexport)
#else
__attribute__((visibility("default")))
#endif
int robot_substeps(double *io, const double *par, const double *table, int n_table, double dt, int n_sub,
                   double *turns, int max_turns, int *n_turns_io)
{
    consts c;
    double x = io[0], y = io[1], vx = io[2], vy = io[3], xf = io[4], yf = io[5], vxf = io[6], vyf = io[7];
    double E_impact = io[9], E_damp = io[10], E_act = io[11], W_ground = io[12], L2 = io[13], E_law = io[16];
    double F_stick = par[7], h2 = 0.5 * dt, w = dt / 6.0, stop_below = par[23];
    double a[13], b[13], cc[13], d[13];
    int stop = (int)par[22], has_turns = par[24] != 0.0, n_turns = *n_turns_io, done = n_sub, i;
    int mark = par[25] != 0.0, mark_i = -1;
    double mark_before = 0.0, mark_after = 0.0;
    c.M = par[0]; c.m = par[1]; c.L = par[2]; c.k = par[3]; c.b = par[4]; c.g = par[5]; c.tau_max = par[6];
    c.F0 = par[8]; c.dF_dy = par[9]; c.dF_dvy = par[10]; c.yf0 = par[11]; c.vyf0 = par[12];
    c.kind = (int)par[13]; c.B = par[14]; c.n_law = par[15]; c.linear = par[16] != 0.0;
    c.tau0 = par[17]; c.dtau_dgamma = par[18]; c.dtau_dgamma_dot = par[19]; c.gamma0 = par[20];
    c.gamma_dot0 = par[21];
    c.held = io[8] != 0.0; c.y_ref = io[14]; c.K = io[15];
    for (i = 0; i < n_sub; i++) {
        double bx = x, by = y, bvx = vx, bvy = vy, bxf = xf, byf = yf, bvxf = vxf, bvyf = vyf;
        double bEi = E_impact, bEd = E_damp, bEa = E_act, bW = W_ground, bL2 = L2, bEl = E_law;
        int bheld = c.held, bn_turns = n_turns;
        double by_ref = c.y_ref, bK = c.K;
        double F, yf_s, vyf_s;
        if (c.kind == 0)
            F = c.F0 + c.dF_dy * (yf - c.yf0) + c.dF_dvy * (vyf - c.vyf0);
        else
            F = law_force(yf, vyf, &c);
        if (!(F > 0.0))
            F = 0.0;
        if (!c.held && F >= F_stick) {
            E_impact += 0.5 * c.m * pow(vxf, 2.0);
            vxf = 0.0;
            c.held = 1;
        } else {
            c.held = c.held && F >= F_stick;
        }
        yf_s = yf;
        vyf_s = vyf;
        RATES(x, y, vx, vy, xf, yf, vxf, vyf, a);
        RATES(x + h2 * a[0], y + h2 * a[1], vx + h2 * a[2], vy + h2 * a[3], xf + h2 * a[4], yf + h2 * a[5],
              vxf + h2 * a[6], vyf + h2 * a[7], b);
        RATES(x + h2 * b[0], y + h2 * b[1], vx + h2 * b[2], vy + h2 * b[3], xf + h2 * b[4], yf + h2 * b[5],
              vxf + h2 * b[6], vyf + h2 * b[7], cc);
        RATES(x + dt * cc[0], y + dt * cc[1], vx + dt * cc[2], vy + dt * cc[3], xf + dt * cc[4], yf + dt * cc[5],
              vxf + dt * cc[6], vyf + dt * cc[7], d);
        x += w * (a[0] + 2.0 * (b[0] + cc[0]) + d[0]);
        y += w * (a[1] + 2.0 * (b[1] + cc[1]) + d[1]);
        vx += w * (a[2] + 2.0 * (b[2] + cc[2]) + d[2]);
        vy += w * (a[3] + 2.0 * (b[3] + cc[3]) + d[3]);
        xf += w * (a[4] + 2.0 * (b[4] + cc[4]) + d[4]);
        yf += w * (a[5] + 2.0 * (b[5] + cc[5]) + d[5]);
        vxf += w * (a[6] + 2.0 * (b[6] + cc[6]) + d[6]);
        vyf += w * (a[7] + 2.0 * (b[7] + cc[7]) + d[7]);
        E_damp += w * (a[8] + 2.0 * (b[8] + cc[8]) + d[8]);
        E_act += w * (a[9] + 2.0 * (b[9] + cc[9]) + d[9]);
        W_ground += w * (a[10] + 2.0 * (b[10] + cc[10]) + d[10]);
        L2 += w * (a[11] + 2.0 * (b[11] + cc[11]) + d[11]);
        E_law += w * (a[12] + 2.0 * (b[12] + cc[12]) + d[12]);
        if (c.kind != 0 && vyf > 0.0 && 0.0 >= vyf_s && yf_s < c.y_ref) {   /* maximum compression: hand over */
            double y_turn = turn_height(yf_s, vyf_s, yf, vyf, dt);
            if (n_turns < n_table) {
                double K_r = table[2 * n_turns], ratio = table[2 * n_turns + 1];
                if (ratio != 1.0 || K_r != c.K) {
                    c.y_ref = y_turn + (c.y_ref - y_turn) * ratio;
                    c.K = K_r;
                }
            }
            if (has_turns && n_turns < max_turns)
                turns[n_turns] = y_turn;
            n_turns += 1;
        }
        if (mark && mark_i < 0 && vy <= 0.0 && bvy > 0.0) {   /* the body's apex in this substep */
            mark_i = i;
            mark_before = bvy;
            mark_after = vy;
        }
        if ((stop == 1 && yf < stop_below) || (stop == 2 && vyf > 0.0 && law_force(yf, vyf, &c) < stop_below)) {
            /* the foot reaches the ground in this substep, or the force (after the substep's
             * hand-over) falls below the level: undo it, its hand-over too */
            x = bx; y = by; vx = bvx; vy = bvy; xf = bxf; yf = byf; vxf = bvxf; vyf = bvyf;
            E_impact = bEi; E_damp = bEd; E_act = bEa; W_ground = bW; L2 = bL2; E_law = bEl; c.held = bheld;
            c.y_ref = by_ref; c.K = bK; n_turns = bn_turns;
            if (mark_i == i)
                mark_i = -1;
            done = i;
            break;
        }
    }
    io[0] = x; io[1] = y; io[2] = vx; io[3] = vy; io[4] = xf; io[5] = yf; io[6] = vxf; io[7] = vyf;
    io[8] = c.held; io[9] = E_impact; io[10] = E_damp; io[11] = E_act; io[12] = W_ground; io[13] = L2;
    io[14] = c.y_ref; io[15] = c.K; io[16] = E_law;
    if (mark) {
        io[17] = mark_i; io[18] = mark_before; io[19] = mark_after;
    }
    *n_turns_io = n_turns;
    for (i = 0; i < 17; i++)
        if (!isfinite(io[i]))
            return -1;
    return done;
}

/* The controller's stance prediction in C: controller/stance_model.py `simulate_stance` (its
 * RK4 `_stepper` and the liftoff located by `_locate`) written out operation for operation, in
 * the same order, so that it gives the same numbers (IEEE double, no fused multiply-add; tested
 * bit for bit against the Python). The controller FMU loads it with ctypes when the build
 * shipped it for the platform, and runs the Python otherwise or where this returns -1 (a
 * division by zero, where Python raises).
 *
 * in: px, py, vx, vy (the body relative to the foot pivot at touchdown), tau, M, L, k, b, g, dt
 * out: T, l_dot_sq, px, py, vx, vy at liftoff
 * Returns 1 (a liftoff), 0 (the leg collapses below 0.2 L, a state not finite, or no liftoff
 * within 2 s), -1 (the Python must run it).
 */
#include <math.h>

typedef struct {
    double M, L, k, b, g, tau;
    int bad;
} model;

static void step(const model *m, const double *s, double dt, double *out)
{
    double px = s[0], py = s[1], vx = s[2], vy = s[3], q = s[4];
    double h2 = 0.5 * dt, l, sg, cg, l_dot, F_s, w;
    double a1x, a1y, q1, a2x, a2y, q2, a3x, a3y, q3, a4x, a4y, q4, v2x, v2y, v3x, v3y, v4x, v4y;
    double x2, y2, x3, y3, x4, y4;
    l = sqrt(px * px + py * py);
    if (l == 0.0) { ((model *)m)->bad = 1; return; }
    sg = -px / l; cg = py / l;
    l_dot = (px * vx + py * vy) / l;
    F_s = m->k * (m->L - l) - m->b * l_dot;
    a1x = (-F_s * sg - m->tau * cg / l) / m->M; a1y = (F_s * cg - m->tau * sg / l) / m->M - m->g; q1 = l_dot * l_dot;
    v2x = vx + h2 * a1x; v2y = vy + h2 * a1y;
    x2 = px + h2 * vx; y2 = py + h2 * vy;
    l = sqrt(x2 * x2 + y2 * y2);
    if (l == 0.0) { ((model *)m)->bad = 1; return; }
    sg = -x2 / l; cg = y2 / l;
    l_dot = (x2 * v2x + y2 * v2y) / l;
    F_s = m->k * (m->L - l) - m->b * l_dot;
    a2x = (-F_s * sg - m->tau * cg / l) / m->M; a2y = (F_s * cg - m->tau * sg / l) / m->M - m->g; q2 = l_dot * l_dot;
    v3x = vx + h2 * a2x; v3y = vy + h2 * a2y;
    x3 = px + h2 * v2x; y3 = py + h2 * v2y;
    l = sqrt(x3 * x3 + y3 * y3);
    if (l == 0.0) { ((model *)m)->bad = 1; return; }
    sg = -x3 / l; cg = y3 / l;
    l_dot = (x3 * v3x + y3 * v3y) / l;
    F_s = m->k * (m->L - l) - m->b * l_dot;
    a3x = (-F_s * sg - m->tau * cg / l) / m->M; a3y = (F_s * cg - m->tau * sg / l) / m->M - m->g; q3 = l_dot * l_dot;
    v4x = vx + dt * a3x; v4y = vy + dt * a3y;
    x4 = px + dt * v3x; y4 = py + dt * v3y;
    l = sqrt(x4 * x4 + y4 * y4);
    if (l == 0.0) { ((model *)m)->bad = 1; return; }
    sg = -x4 / l; cg = y4 / l;
    l_dot = (x4 * v4x + y4 * v4y) / l;
    F_s = m->k * (m->L - l) - m->b * l_dot;
    a4x = (-F_s * sg - m->tau * cg / l) / m->M; a4y = (F_s * cg - m->tau * sg / l) / m->M - m->g; q4 = l_dot * l_dot;
    w = dt / 6.0;
    out[0] = px + w * (vx + 2 * v2x + 2 * v3x + v4x);
    out[1] = py + w * (vy + 2 * v2y + 2 * v3y + v4y);
    out[2] = vx + w * (a1x + 2 * a2x + 2 * a3x + a4x);
    out[3] = vy + w * (a1y + 2 * a2y + 2 * a3y + a4y);
    out[4] = q + w * (q1 + 2 * q2 + 2 * q3 + q4);
}

static double lift(const model *m, const double *s)
{
    double px = s[0], py = s[1], vx = s[2], vy = s[3];
    double l = sqrt(px * px + py * py), sg, cg, l_dot, F_s;
    if (l == 0.0) { ((model *)m)->bad = 1; return 0.0; }
    sg = -px / l; cg = py / l;
    l_dot = (px * vx + py * vy) / l;
    F_s = m->k * (m->L - l) - m->b * l_dot;
    return F_s * cg - m->tau * sg / l;
}

#if defined(_WIN32)
__declspec(dllexport)
#else
__attribute__((visibility("default")))
#endif
int stance_predict(const double *in, double *out)
{
    model m;
    double s[5], nxt[5], state[5], f0, f1, t = 0.0, dt = in[10], floor_;
    int i;
    m.tau = in[4]; m.M = in[5]; m.L = in[6]; m.k = in[7]; m.b = in[8]; m.g = in[9]; m.bad = 0;
    floor_ = 0.2 * m.L;
    s[0] = in[0]; s[1] = in[1]; s[2] = in[2]; s[3] = in[3]; s[4] = 0.0;
    f0 = lift(&m, s);
    while (t < 2.0) {
        step(&m, s, dt, nxt);
        if (m.bad)
            return -1;
        if (nxt[1] < floor_ || !(isfinite(nxt[0]) && isfinite(nxt[1]) && isfinite(nxt[2]) && isfinite(nxt[3])
                                 && isfinite(nxt[4])))
            return 0;
        f1 = lift(&m, nxt);
        if (m.bad)
            return -1;
        if (f0 > 0.0 && 0.0 >= f1) {   /* _locate: secant/bisection on the length of one RK4 step */
            double lo = 0.0, hi = dt, flo = f0, fhi = f1, theta = dt, ft;
            for (i = 0; i < 40; i++) {
                theta = fhi != flo ? hi - fhi * (hi - lo) / (fhi - flo) : 0.5 * (lo + hi);
                if (!(lo < theta && theta < hi))
                    theta = 0.5 * (lo + hi);
                step(&m, s, theta, state);
                if (m.bad)
                    return -1;
                ft = lift(&m, state);
                if (m.bad)
                    return -1;
                if (fabs(ft) < 1e-11 || hi - lo < 1e-13)
                    break;
                if (ft > 0) {
                    lo = theta; flo = ft;
                } else {
                    hi = theta; fhi = ft;
                }
            }
            out[0] = t + theta; out[1] = state[4];
            out[2] = state[0]; out[3] = state[1]; out[4] = state[2]; out[5] = state[3];
            return 1;
        }
        for (i = 0; i < 5; i++)
            s[i] = nxt[i];
        f0 = f1;
        t = t + dt;
    }
    return 0;
}

/* Plain C baseline of the batch benchmark (benchmarks/run.py, figure 3): many independent
 * closed loops of the default controller at velocity level, spread over all cores with
 * OpenMP.  Written from the equations of benchmarks/reference.py (the plain-Python version
 * of the same loop) and the sampling rule of cybercarpet.simulation:
 *
 *   controller (one sample at t_k): the sampled observer (14)-(15) of paper 1, the smooth
 *     law (10)-(11), the feedforward (13) with |omega_f| <= wf_max;
 *   plant: eq. (3) of paper 1 plus the virtual-world frame (state layout of
 *     cybercarpet.model), the walker's intention from its segment table, the command
 *     (v, omega) held over [t_k, t_k+1), one classical RK4 step per sample at 1 kHz, cut at
 *     the starts of intention segments that fall inside a sample interval;
 *   metrics at every sample t_0 .. t_N (as the batch simulator keeps them): max radius,
 *     peak |v|, |omega|, |a|, |eta| (a, eta: the acceleration of the velocity step) and
 *     peak apparent acceleration (paper 2, Sect. V).
 *
 * The cosines and sines of theta, theta_w and phi are computed once per RK4 step and
 * rotated through the stages by the angle increments (cos/sin of an increment below 0.05
 * rad from its Taylor series to the 8th order, exact in double precision), as cybercarpet
 * does: the baseline has the same arithmetic cost per step, so that the comparison is one
 * of how the kernel is organised and compiled, not of the algorithm.
 *
 * Build: gcc -O2 -fopenmp closed_loop.c -o closed_loop -lm
 * Use:   closed_loop IN OUT
 *   IN  (float64, native byte order): n_loops, n_steps, dt, n_tables, the row count of each
 *       table, each table (rows x 16, the columns of cybercarpet.walker), then per loop
 *       13 values: table index, k, k_w, wf_max, and the 9 start states;
 *   OUT (float64): per loop the final state (9), max radius, peak |v|, peak |omega|,
 *       peak |a|, peak |eta|, peak apparent acceleration, samples run (16 values).
 * Prints the wall time of the parallel loop (s) and the number of OpenMP threads.
 */

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { X, Y, TH, THW, OX, OY, PHI, V, W, N_STATE };
enum { N_COLS = 16, N_IN = 13, N_OUT = 16 };
/* segment columns (cybercarpet.walker) */
enum { T0, UF0, UF1, UL0, UL1, OM0, OM1, VX0, VX1, VY0, VY1, UF2, UL2, OM2, VX2, VY2 };

typedef struct {
    const double *rows; /* n x N_COLS */
    long n;
} Table;

/* (cos(b + d), sin(b + d)) from c = cos b, s = sin b */
static inline void rotate(double *c, double *s, double d)
{
    double cd, sd;
    if (fabs(d) < 0.05) {
        double d2 = d * d;
        cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 / 40320.0)));
        sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 / 5040.0)));
    } else {
        cd = cos(d);
        sd = sin(d);
    }
    double c0 = *c, s0 = *s;
    *c = c0 * cd - s0 * sd;
    *s = s0 * cd + c0 * sd;
}

/* the segment that holds t (right-continuous), searched from the previous one */
static inline long segment(const Table *tb, double t, long i)
{
    while (i + 1 < tb->n && tb->rows[(i + 1) * N_COLS + T0] <= t)
        i++;
    while (i > 0 && tb->rows[i * N_COLS + T0] > t)
        i--;
    return i;
}

/* the walker's intention on segment i at t: u_fwd, u_lat, Omega_w, vx, vy */
static inline void intention(const Table *tb, long i, double t, double u[5])
{
    const double *r = tb->rows + i * N_COLS;
    double tau = t - r[T0];
    u[0] = r[UF0] + tau * (r[UF1] + tau * r[UF2]);
    u[1] = r[UL0] + tau * (r[UL1] + tau * r[UL2]);
    u[2] = r[OM0] + tau * (r[OM1] + tau * r[OM2]);
    u[3] = r[VX0] + tau * (r[VX1] + tau * r[VX2]);
    u[4] = r[VY0] + tau * (r[VY1] + tau * r[VY2]);
}

/* eq. (3) of paper 1 with the virtual-world frame, velocity level (v, omega held);
 * tr = cos/sin of theta, theta_w, phi at state s */
static inline void rhs(const Table *tb, long i, double t, const double *s, const double tr[6],
                       double ds[N_STATE])
{
    double u[5];
    intention(tb, i, t, u);
    double cth = tr[0], sth = tr[1], cw = tr[2], sw = tr[3], cp = tr[4], sp = tr[5];
    double vwx = cw * u[0] - sw * u[1] + cp * u[3] - sp * u[4];
    double vwy = sw * u[0] + cw * u[1] + sp * u[3] + cp * u[4];
    double v = s[V], w = s[W];
    ds[X] = -v * cth + s[Y] * w + vwx;
    ds[Y] = -v * sth - s[X] * w + vwy;
    ds[TH] = w;
    ds[THW] = -w + u[2];
    ds[OX] = -v * cth + s[OY] * w;
    ds[OY] = -v * sth - s[OX] * w;
    ds[PHI] = -w;
    ds[V] = 0.0;
    ds[W] = 0.0;
}

/* cos/sin of the angles of s rotated from those of s0 (tr0) */
static inline void stage_trig(const double *s, const double *s0, const double tr0[6],
                              double tr[6])
{
    memcpy(tr, tr0, 6 * sizeof(double));
    rotate(&tr[0], &tr[1], s[TH] - s0[TH]);
    rotate(&tr[2], &tr[3], s[THW] - s0[THW]);
    rotate(&tr[4], &tr[5], s[PHI] - s0[PHI]);
}

/* one classical RK4 step from t to t + h on segment i; tr: cos/sin of s, updated */
static void rk4(const Table *tb, long i, double t, double h, double s[N_STATE], double tr[6])
{
    double k1[N_STATE], k2[N_STATE], k3[N_STATE], k4[N_STATE], q[N_STATE], trq[6];
    rhs(tb, i, t, s, tr, k1);
    for (int j = 0; j < N_STATE; j++)
        q[j] = s[j] + 0.5 * h * k1[j];
    stage_trig(q, s, tr, trq);
    rhs(tb, i, t + 0.5 * h, q, trq, k2);
    for (int j = 0; j < N_STATE; j++)
        q[j] = s[j] + 0.5 * h * k2[j];
    stage_trig(q, s, tr, trq);
    rhs(tb, i, t + 0.5 * h, q, trq, k3);
    for (int j = 0; j < N_STATE; j++)
        q[j] = s[j] + h * k3[j];
    stage_trig(q, s, tr, trq);
    rhs(tb, i, t + h, q, trq, k4);
    double inc[N_STATE];
    for (int j = 0; j < N_STATE; j++) {
        inc[j] = h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        s[j] += inc[j];
    }
    rotate(&tr[0], &tr[1], inc[TH]);
    rotate(&tr[2], &tr[3], inc[THW]);
    rotate(&tr[4], &tr[5], inc[PHI]);
}

/* one sample interval [t0, t1], cut at the segment starts inside it; returns the segment */
static long interval(const Table *tb, double t0, double t1, double s[N_STATE], double tr[6],
                     long hint)
{
    double eps = 1e-9 * (t1 - t0), t = t0;
    for (;;) {
        hint = segment(tb, t + eps, hint);
        double t_next = hint + 1 < tb->n ? tb->rows[(hint + 1) * N_COLS + T0] : INFINITY;
        if (t_next < t1 - eps) {
            rk4(tb, hint, t, t_next - t, s, tr);
            t = t_next;
        } else {
            rk4(tb, hint, t, t1 - t, s, tr);
            return hint;
        }
    }
}

static inline double sat(double z, double lim) { return z > lim ? lim : (z < -lim ? -lim : z); }

/* one closed loop: samples t_0 .. t_n; writes N_OUT values to res */
static void run(const Table *tb, const double *in, long n, double dt, double *res)
{
    double k = in[1], kw = in[2], wf_max = in[3];
    double beta = exp(-kw * dt);
    double s[N_STATE], tr[6];
    memcpy(s, in + 4, sizeof s);
    tr[0] = cos(s[TH]); tr[1] = sin(s[TH]);
    tr[2] = cos(s[THW]); tr[3] = sin(s[THW]);
    tr[4] = cos(s[PHI]); tr[5] = sin(s[PHI]);
    double px = 0, py = 0, pth = 0, vhx = 0, vhy = 0;
    double max_r = 0, pk_v = 0, pk_w = 0, pk_a = 0, pk_eta = 0, pk_app = 0;
    long hint = 0, k_run = n + 1;
    for (long kk = 0; kk <= n; kk++) {
        double t = kk * dt;
        double x = s[X], y = s[Y], th = s[TH];
        /* observer (14)-(15), sampled: the walker's own displacement, filtered */
        if (kk > 0) {
            double thm = 0.5 * (pth + th);
            double bx = -s[V] * cos(thm) + s[W] * 0.5 * (py + y);
            double by = -s[V] * sin(thm) - s[W] * 0.5 * (px + x);
            vhx = beta * vhx + (1.0 - beta) * ((x - px) / dt - bx);
            vhy = beta * vhy + (1.0 - beta) * ((y - py) / dt - by);
        }
        px = x;
        py = y;
        pth = th;
        double cth = cos(th), sth = sin(th);
        double d = x * cth + y * sth, sg = d >= 0.0 ? 1.0 : -1.0;
        double r2 = x * x + y * y, r = sqrt(r2);
        /* smooth law (10)-(11) + feedforward (13) */
        double q = -sth * vhx + cth * vhy;
        double wff = r > 0.0 ? sat(q / r, wf_max) : (q > 0.0 ? wf_max : (q < 0.0 ? -wf_max : 0.0));
        double v_c = k * r2 * sg + cth * vhx + sth * vhy;
        double w_c = k * (y * cth - x * sth) * sg + wff;
        double a = (v_c - s[V]) / dt, eta = (w_c - s[W]) / dt;
        s[V] = v_c;
        s[W] = w_c;
        /* what the walker feels at t_k: apparent accelerations, paper 2, Sect. V */
        double u[5];
        hint = segment(tb, t, hint);
        intention(tb, hint, t, u);
        double cw = tr[2], sw = tr[3], cp = tr[4], sp = tr[5];
        double vwx = cw * u[0] - sw * u[1] + cp * u[3] - sp * u[4];
        double vwy = sw * u[0] + cw * u[1] + sp * u[3] + cp * u[4];
        double u_fwd = cw * vwx + sw * vwy, u_lat = -sw * vwx + cw * vwy;
        double ix = a * tr[0] - eta * y, iy = a * tr[1] + eta * x, w2 = w_c * w_c;
        double acc_x = cw * ix + sw * iy + w2 * (cw * x + sw * y) - 2.0 * w_c * u_lat;
        double acc_y = -sw * ix + cw * iy + w2 * (-sw * x + cw * y) + 2.0 * w_c * u_fwd;
        if (!(isfinite(x) && isfinite(y) && isfinite(th) && isfinite(v_c) && isfinite(w_c)
              && isfinite(a) && isfinite(eta) && isfinite(acc_x) && isfinite(acc_y))) {
            k_run = kk;
            break;
        }
        max_r = fmax(max_r, r);
        pk_v = fmax(pk_v, fabs(v_c));
        pk_w = fmax(pk_w, fabs(w_c));
        pk_a = fmax(pk_a, fabs(a));
        pk_eta = fmax(pk_eta, fabs(eta));
        pk_app = fmax(pk_app, hypot(acc_x, acc_y));
        if (kk < n)
            hint = interval(tb, t, t + dt, s, tr, hint);
    }
    memcpy(res, s, sizeof s);
    res[9] = max_r;
    res[10] = pk_v;
    res[11] = pk_w;
    res[12] = pk_a;
    res[13] = pk_eta;
    res[14] = pk_app;
    res[15] = (double)k_run;
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: %s IN OUT\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "rb");
    if (!f) {
        perror(argv[1]);
        return 2;
    }
    fseek(f, 0, SEEK_END);
    long n_bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    double *buf = malloc(n_bytes);
    if (!buf || fread(buf, 1, n_bytes, f) != (size_t)n_bytes) {
        fprintf(stderr, "%s: cannot read\n", argv[1]);
        return 2;
    }
    fclose(f);
    long n_loops = (long)buf[0], n_steps = (long)buf[1], n_tables = (long)buf[3];
    double dt = buf[2];
    Table *tables = malloc(n_tables * sizeof *tables);
    const double *p = buf + 4 + n_tables;
    for (long j = 0; j < n_tables; j++) {
        tables[j].n = (long)buf[4 + j];
        tables[j].rows = p;
        p += tables[j].n * N_COLS;
    }
    if ((p - buf + n_loops * N_IN) * (long)sizeof(double) != n_bytes) {
        fprintf(stderr, "%s: size does not match its header\n", argv[1]);
        return 2;
    }
    double *out = malloc(n_loops * N_OUT * sizeof(double));
    double t0 = omp_get_wtime();
#pragma omp parallel for schedule(dynamic, 16)
    for (long i = 0; i < n_loops; i++) {
        const double *in = p + i * N_IN;
        run(&tables[(long)in[0]], in, n_steps, dt, out + i * N_OUT);
    }
    double wall = omp_get_wtime() - t0;
    f = fopen(argv[2], "wb");
    if (!f || fwrite(out, sizeof(double), n_loops * N_OUT, f) != (size_t)(n_loops * N_OUT)) {
        fprintf(stderr, "%s: cannot write\n", argv[2]);
        return 2;
    }
    fclose(f);
    printf("%.9f %d\n", wall, omp_get_max_threads());
    return 0;
}

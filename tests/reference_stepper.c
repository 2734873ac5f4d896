/* The arithmetic an FMU of a block must reproduce, written plainly: the
 * block's own CasADi functions (compiled from their code as generated, no
 * graph rebuilt, nothing hoisted, nothing fused) called as the wrapper's FMI
 * semantics say (fmu/c/fmi2Functions.c):
 *
 *   at each communication point t_j with inputs u_j:
 *     a sample instant (t_j within 1e-6 Ts of start + n Ts):
 *         z_eval = update(start + n Ts, x, z, u_j, p), y_j = outputs(t_j, x, z_eval, u_j, p)
 *     otherwise y_j = outputs(t_j, x, z, u_j, p)
 *   then the step to t_{j+1}: commit the due sample (z = update(...), n += 1),
 *   and for every sample instant inside the step integrate up to it and
 *   commit it; integrate in ceil((t1 - t0) / solver_step - 1e-9) classical
 *   RK4 substeps of four derivative calls each, inputs held.
 *
 * tests/test_fmu_arithmetic.py runs a block's FMU in its scenario and this
 * on the same inputs, and compares every output at every point bit for bit. */
#include <math.h>
#include <string.h>

typedef int (*casadi_fn)(const double **, double **, long long *, double *, int);

typedef struct {
    casadi_fn derivatives, outputs, update, initial;
    int nx, nz, nu, ny;
    double start, ts, solver_step;
    long long *iw;
    double *w;
    const double *p;
} Ref;

#define MAXN 1024

static int call(const Ref *r, casadi_fn f, double t, const double *x, const double *z, const double *u, double *r0,
                double *r1) {
    const double *arg[5];
    double *res[2];
    arg[0] = &t; arg[1] = x; arg[2] = z; arg[3] = u; arg[4] = r->p;
    res[0] = r0; res[1] = r1;
    return f(arg, res, r->iw, r->w, 0);
}

static int rk4(const Ref *r, double t, double h, double *x, const double *z, const double *u) {
    double k1[MAXN], k2[MAXN], k3[MAXN], k4[MAXN], xs[MAXN];
    int i;
    if (call(r, r->derivatives, t, x, z, u, k1, NULL)) return 1;
    for (i = 0; i < r->nx; i++) xs[i] = x[i] + 0.5 * h * k1[i];
    if (call(r, r->derivatives, t + 0.5 * h, xs, z, u, k2, NULL)) return 1;
    for (i = 0; i < r->nx; i++) xs[i] = x[i] + 0.5 * h * k2[i];
    if (call(r, r->derivatives, t + 0.5 * h, xs, z, u, k3, NULL)) return 1;
    for (i = 0; i < r->nx; i++) xs[i] = x[i] + h * k3[i];
    if (call(r, r->derivatives, t + h, xs, z, u, k4, NULL)) return 1;
    for (i = 0; i < r->nx; i++) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    return 0;
}

static int integrate(const Ref *r, double t0, double t1, double *x, const double *z, const double *u) {
    double n, h;
    long k;
    if (r->nx == 0 || t1 - t0 <= 0) return 0;
    n = ceil((t1 - t0) / r->solver_step - 1e-9);
    if (n < 1.0) n = 1.0;
    h = (t1 - t0) / n;
    for (k = 0; k < (long)n; k++)
        if (rk4(r, t0 + (double)k * h, h, x, z, u)) return 1;
    return 0;
}

static int commit(const Ref *r, double tk, const double *x, double *z, const double *u, double *n_samples) {
    double zn[MAXN];
    if (call(r, r->update, tk, x, z, u, zn, NULL)) return 1;
    memcpy(z, zn, sizeof(double) * (size_t)r->nz);
    *n_samples += 1.0;
    return 0;
}

/* Points 0 .. n_points at times[0 .. n_points] (a step after each but the
 * last); inputs u_j = U[j * nu ..]; outputs into Y[j * ny ..]. Returns 0, or
 * 1 + j when a function failed at point j. */
int reference_run(const Ref *r, const double *times, long n_points, const double *U, double *Y) {
    double x[MAXN], z[MAXN], zero[MAXN], zev[MAXN], n_samples = 0.0;
    long j;
    if (r->nx > MAXN || r->nz > MAXN) return -1;
    memset(zero, 0, sizeof zero);
    if (call(r, r->initial, times[0], zero, zero, U, x, z)) return 1;
    for (j = 0; j <= n_points; j++) {
        double t = times[j];
        const double *u = U + (size_t)j * (size_t)r->nu;
        double next = r->start + n_samples * r->ts;
        int due = r->nz > 0 && fabs(t - next) <= 1e-6 * r->ts;
        if (due) {
            if (call(r, r->update, next, x, z, u, zev, NULL)) return 1 + (int)j;
            if (call(r, r->outputs, t, x, zev, u, Y + (size_t)j * (size_t)r->ny, NULL)) return 1 + (int)j;
        } else if (call(r, r->outputs, t, x, z, u, Y + (size_t)j * (size_t)r->ny, NULL)) {
            return 1 + (int)j;
        }
        if (j == n_points) break;
        {
            double end = times[j + 1], tk;
            if (due && commit(r, next, x, z, u, &n_samples)) return 1 + (int)j;
            if (r->nz > 0) {
                for (tk = r->start + n_samples * r->ts; tk < end - 1e-6 * r->ts; tk = r->start + n_samples * r->ts) {
                    if (integrate(r, t, tk, x, z, u)) return 1 + (int)j;
                    t = tk;
                    if (commit(r, tk, x, z, u, &n_samples)) return 1 + (int)j;
                }
            }
            if (integrate(r, t, end, x, z, u)) return 1 + (int)j;
        }
    }
    return 0;
}

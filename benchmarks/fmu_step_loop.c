/* C loops for benchmarks/bench_fmu.py: the plant FMU's fmi2DoStep through
 * its shared library, against the same RK4 over the generated model
 * functions called directly (the floor: no FMI layer at all). */
#include <dlfcn.h>
#include <stddef.h>
#include <string.h>
#include <time.h>

typedef int (*doStep_t)(void *, double, double, int);
typedef int (*casadi_fn)(const double **, double **, long long *, double *, int);

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* ns per fmi2DoStep of h on an initialized instance; -1 if a step fails. */
double fmi_loop(const char *lib, void *instance, long n, double h) {
    void *handle = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
    doStep_t step = handle ? (doStep_t)dlsym(handle, "fmi2DoStep") : NULL;
    double t0, t1;
    long k;
    if (!step) return -2;
    t0 = now();
    for (k = 0; k < n; k++)
        if (step(instance, (double)k * h, h, 1) != 0) return -1;
    t1 = now();
    return (t1 - t0) / (double)n * 1e9;
}

/* ns per RK4 step over a generated `derivatives(t, x, z, u, p)` function. */
double direct_loop(casadi_fn f, long n, double h, const double *p) {
    double x[4] = {0.3, 0.2, 0.0, 0.0}, xs[4], k1[4], k2[4], k3[4], k4[4], u[4] = {1, 0, 0, 0}, t = 0, z = 0;
    const double *arg[8];
    double *res[4];
    long long iw[8];
    double w[64];
    double t0, t1;
    long k;
    int i;
    arg[2] = &z; arg[3] = u; arg[4] = p;
    t0 = now();
    for (k = 0; k < n; k++) {
        arg[0] = &t; arg[1] = x; res[0] = k1; f(arg, res, iw, w, 0);
        for (i = 0; i < 4; i++) xs[i] = x[i] + 0.5 * h * k1[i];
        arg[1] = xs; res[0] = k2; f(arg, res, iw, w, 0);
        for (i = 0; i < 4; i++) xs[i] = x[i] + 0.5 * h * k2[i];
        res[0] = k3; f(arg, res, iw, w, 0);
        for (i = 0; i < 4; i++) xs[i] = x[i] + h * k3[i];
        res[0] = k4; f(arg, res, iw, w, 0);
        for (i = 0; i < 4; i++) x[i] += h / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
        t += h;
    }
    t1 = now();
    return x[0] != x[0] ? -1 : (t1 - t0) / (double)n * 1e9;
}

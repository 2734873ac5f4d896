/* C loops for benchmarks/bench_fmu.py (the per-FMU cost breakdown).
 *
 * replay():        one FMU driven as the master drives it: at every one of
 *                  its communication points the master's get/set ops for it,
 *                  in the master's order, with the input values recorded in a
 *                  real run, then fmi2DoStep. Nothing else is in the loop.
 * time_function(): one CasADi-generated function called directly (no FMI
 *                  layer) with fixed arguments, the floor of what the FMU
 *                  must compute.
 * Both return nanoseconds per call, measured over the whole loop with one
 * clock reading at each end. */
#include <stddef.h>
#include <time.h>

typedef int (*doStep_t)(void *, double, double, int);
typedef int (*setReal_t)(void *, const unsigned *, size_t, const double *);
typedef int (*getReal_t)(void *, const unsigned *, size_t, double *);
typedef int (*setInt_t)(void *, const unsigned *, size_t, const int *);
typedef int (*getInt_t)(void *, const unsigned *, size_t, int *);
typedef int (*casadi_fn)(const double **, double **, long long *, double *, int);

typedef struct {
    doStep_t doStep;
    setReal_t setReal;
    getReal_t getReal;
    setInt_t setInteger;
    getInt_t getInteger;
    setInt_t setBoolean;
    getInt_t getBoolean;
} Fmi;

/* One master op on this FMU: set (from trace columns col..col+n-1) or get. */
typedef struct {
    int set;
    int type;           /* 0 Real, 1 Integer, 2 Boolean */
    int n;
    const unsigned *vrs;
    int col;            /* set: first trace column; get: first column of the row written to got */
} BenchOp;

#define WIDTH 512

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return 1e9 * (double)ts.tv_sec + (double)ts.tv_nsec;
}

/* Not inlined: the callgrind run of bench_fmu.py collects the costs inside
 * run_op and step_fmu only, i.e. exactly the calls into the FMU. */
#if defined(__GNUC__)
#define NOINLINE __attribute__((noinline))
#else
#define NOINLINE
#endif

NOINLINE int step_fmu(const Fmi *f, void *inst, double t, double h) { return f->doStep(inst, t, h, 1); }

NOINLINE int run_op(const Fmi *f, void *inst, const BenchOp *o, const double *in, double *out) {
    double r[WIDTH];
    int iv[WIDTH], i, st;
    if (o->n > WIDTH) return 3;
    if (o->set) {
        if (o->type == 0) return f->setReal(inst, o->vrs, (size_t)o->n, in + o->col);
        for (i = 0; i < o->n; i++) iv[i] = o->type == 2 ? in[o->col + i] != 0.0 : (int)in[o->col + i];
        return (o->type == 1 ? f->setInteger : f->setBoolean)(inst, o->vrs, (size_t)o->n, iv);
    }
    if (o->type == 0) {
        st = f->getReal(inst, o->vrs, (size_t)o->n, r);
        for (i = 0; i < o->n; i++) out[o->col + i] = r[i];
        return st;
    }
    st = (o->type == 1 ? f->getInteger : f->getBoolean)(inst, o->vrs, (size_t)o->n, iv);
    for (i = 0; i < o->n; i++) out[o->col + i] = (double)iv[i];
    return st;
}

/* Points 0 .. n_points-1 at times[j] (n_points + 1 times: the last is the end
 * of the last step). trace: n_points rows of trace_len; got: n_points rows of
 * got_len. Returns ns per point, or -1 - j if a call failed at point j. */
double replay(const Fmi *f, void *inst, const BenchOp *ops, int n_ops, const double *trace, int trace_len,
              const double *times, long n_points, double *got, int got_len) {
    double t0 = now_ns();
    long j;
    int i;
    for (j = 0; j < n_points; j++) {
        const double *in = trace + (size_t)j * (size_t)trace_len;
        double *out = got + (size_t)j * (size_t)got_len;
        for (i = 0; i < n_ops; i++)
            if (run_op(f, inst, &ops[i], in, out) > 1) return -1.0 - (double)j;
        if (step_fmu(f, inst, times[j], times[j + 1] - times[j]) > 1) return -1.0 - (double)j;
    }
    return (now_ns() - t0) / (double)n_points;
}

/* ns per call of a generated function with fixed arguments. */
double time_function(casadi_fn fn, const double **arg, double **res, long long *iw, double *w, long n) {
    double t0 = now_ns();
    long k;
    for (k = 0; k < n; k++)
        if (fn(arg, res, iw, w, 0)) return -1.0;
    return (now_ns() - t0) / (double)n;
}

/* C loops for benchmarks/bench_fmu.py (the per-FMU cost breakdown).
 *
 * replay():        one FMU driven as the master drives it: at every one of
 *                  its communication points the master's get/set ops for it,
 *                  in the master's order, with the input values recorded in a
 *                  real run, then fmi2DoStep. Nothing else is in the loop.
 *                  With the null_* functions below in place of the FMU's, the
 *                  cost of the calls themselves (the FMI call floor).
 * bare_loop():     the generated functions an FMU step calls, called
 *                  directly in the same data flow (outputs, then the RK4 step
 *                  from the state they were computed at, or the sample's
 *                  update and outputs; the next point starts from the new
 *                  state), with no FMI layer: the floor of what the FMU must
 *                  compute.
 * time_function(): one generated function alone with fixed arguments.
 * All return nanoseconds per call or point, measured over the whole loop with
 * one clock reading at each end. */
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

/* Neither inlined nor specialised for known function pointers: the callgrind
 * run of bench_fmu.py collects the costs inside run_op and step_fmu only,
 * i.e. exactly the calls into the FMU, and the null FMU's calls stay calls. */
#if defined(__GNUC__)
#define NOINLINE __attribute__((noipa))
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
NOINLINE double replay(const Fmi *f, void *inst, const BenchOp *ops, int n_ops, const double *trace, int trace_len,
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

/* ---- the generated functions in an FMU step's data flow ------------------- */

typedef struct {
    casadi_fn out0, out1, step, sample;   /* NULL when the block has none */
    int nx, nz, ny0;
    long long *iw;
    double *w;                            /* CasADi work arrays, large enough for every function */
} Bare;

/* n points at times[j] (step times[j+1] - times[j]) from state x, z (updated in place); inputs u,
 * parameters p and derived values wd held. y receives the outputs. */
double bare_loop(const Bare *b, const double *times, long n, double *x, double *z, const double *u,
                 const double *p, const double *wd, double *y, double *xdot, double *xn, double *zn) {
    const double *arg[8];
    double *res[2];
    double t0 = now_ns(), t, h;
    long j;
    int i;
    for (j = 0; j < n; j++) {
        t = times[j];
        h = times[j + 1] - times[j];
        if (b->sample) {
            arg[0] = &t; arg[1] = &t; arg[2] = x; arg[3] = z; arg[4] = u; arg[5] = p; arg[6] = wd;
            res[0] = zn; res[1] = y;
            if (b->sample(arg, res, b->iw, b->w, 0)) return -1.0;
            for (i = 0; i < b->nz; i++) z[i] = zn[i];
        } else {
            arg[0] = &t; arg[1] = x; arg[2] = z; arg[3] = u; arg[4] = p; arg[5] = wd;
            if (b->out0) {
                res[0] = y;
                if (b->out0(arg, res, b->iw, b->w, 0)) return -1.0;
            }
            if (b->out1) {
                res[0] = y + b->ny0; res[1] = xdot;
                if (b->out1(arg, res, b->iw, b->w, 0)) return -1.0;
            }
        }
        if (b->step) {
            arg[0] = &t; arg[1] = &h; arg[2] = x; arg[3] = z; arg[4] = u; arg[5] = p; arg[6] = wd; arg[7] = xdot;
            res[0] = xn;
            if (b->step(arg, res, b->iw, b->w, 0)) return -1.0;
            for (i = 0; i < b->nx; i++) x[i] = xn[i];
        }
    }
    return (now_ns() - t0) / (double)n;
}

/* ---- the FMI call floor: the same calls into functions that only copy ----- */

#define NULL_SLOTS 4096
typedef struct { double v[NULL_SLOTS]; int iv[NULL_SLOTS]; } NullFmu;

static int null_doStep(void *c, double t, double h, int no) { (void)c; (void)t; (void)h; (void)no; return 0; }
static int null_setReal(void *c, const unsigned *vr, size_t n, const double *v) {
    size_t i; NullFmu *f = (NullFmu *)c;
    for (i = 0; i < n; i++) f->v[vr[i] % NULL_SLOTS] = v[i];
    return 0;
}
static int null_getReal(void *c, const unsigned *vr, size_t n, double *v) {
    size_t i; NullFmu *f = (NullFmu *)c;
    for (i = 0; i < n; i++) v[i] = f->v[vr[i] % NULL_SLOTS];
    return 0;
}
static int null_setInt(void *c, const unsigned *vr, size_t n, const int *v) {
    size_t i; NullFmu *f = (NullFmu *)c;
    for (i = 0; i < n; i++) f->iv[vr[i] % NULL_SLOTS] = v[i];
    return 0;
}
static int null_getInt(void *c, const unsigned *vr, size_t n, int *v) {
    size_t i; NullFmu *f = (NullFmu *)c;
    for (i = 0; i < n; i++) v[i] = f->iv[vr[i] % NULL_SLOTS];
    return 0;
}

/* replay() of the ops on the null FMU. */
double null_replay(const BenchOp *ops, int n_ops, const double *trace, int trace_len, const double *times,
                   long n_points, double *got, int got_len) {
    static NullFmu fmu;
    Fmi f;
    f.doStep = null_doStep; f.setReal = null_setReal; f.getReal = null_getReal;
    f.setInteger = null_setInt; f.getInteger = null_getInt; f.setBoolean = null_setInt; f.getBoolean = null_getInt;
    return replay(&f, &fmu, ops, n_ops, trace, trace_len, times, n_points, got, got_len);
}

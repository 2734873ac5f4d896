/* armcosim native stepping core.
 *
 * Runs the fixed-step master loop over FMI 2 co-simulation slaves without any
 * Python per step.  Python builds the schedule (see cosim/algorithm.py) and
 * passes it here as plain arrays; the semantics are exactly those of the
 * pure-Python loop in cosim/algorithm.py (same calls, same order, same values).
 *
 * Per communication point n (t_n = (t0_ns + n*h_ns) / 1e9):
 *   1. apply events scheduled at n (parameter sets, input overrides);
 *   2. run the ops in order; an op of a slave not due at n (n % k != 0) is
 *      skipped, except a PREFETCH op, which then copies the held value;
 *   3. record the row (values at t_n) if n % rec_every == 0 or n is the last;
 *   4. if n < n_total: doStep every due slave over min(k, n_total-n) base steps.
 * The slaves' fmi2 functions are resolved once with dlopen/dlsym.
 */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

typedef void *fmi2Component;
typedef int (*doStep_t)(fmi2Component, double, double, int);
typedef int (*setReal_t)(fmi2Component, const unsigned *, size_t, const double *);
typedef int (*getReal_t)(fmi2Component, const unsigned *, size_t, double *);
typedef int (*setInt_t)(fmi2Component, const unsigned *, size_t, const int *);
typedef int (*getInt_t)(fmi2Component, const unsigned *, size_t, int *);

enum { T_REAL = 0, T_INT = 1, T_BOOL = 2 };
enum { OP_SET = 0, OP_GET = 1, OP_PREFETCH = 2, OP_ITER_BEGIN = 3, OP_ITER_END = 4 };
enum { EV_SET = 0, EV_PATCH = 1 };
enum { ERR_STATUS = 1, ERR_NONFINITE = 2, ERR_DLSYM = 3, ERR_LOOP = 4 };

typedef struct {
    void *instance;
    int k; /* decimation: steps every k base steps */
    doStep_t doStep;
    setReal_t setReal; getReal_t getReal;
    setInt_t setInteger; getInt_t getInteger;
    setInt_t setBoolean; getInt_t getBoolean;
} Slave;

/* OP_ITER_BEGIN / OP_ITER_END bracket a fixed-point iteration over an
 * algebraic loop: idx = the loop's output slots, held = snapshot slots; for
 * ITER_END, slave = index of its ITER_BEGIN, vrs[0] = max iterations and
 * factor[0] = tolerance (|y - y_prev| <= tol * (1 + |y|)). */
typedef struct {
    int slave, kind, type, n;
    const unsigned *vrs;
    int *idx;            /* buffer slots: source (set) or destination (get/prefetch) */
    const int *held;     /* prefetch: slot copied when the source slave is not due */
    const double *factor, *offset; /* set: linear transformation, NULL for none */
} Op;

typedef struct {
    long long step;
    int kind, slave, type;
    unsigned vr;
    double value;
    int op, pos, slot; /* EV_PATCH: ops[op].idx[pos] = slot; buf[slot] = value */
} Event;

typedef struct {
    int n_slaves; Slave *slaves;
    int n_ops; Op *ops;
    double *buf;
    int n_rec; const int *rec;
    int n_events; const Event *events; int next_event;
    long long t0_ns, h_ns, n_total;
    int timing; long long *t_sum, *t_max, *t_count;
    double *scratch; int *iscratch; /* sized >= largest op */
    /* error report */
    int err_kind, err_slave, err_status, err_op, err_pos; long long err_step; const char *err_func;
    long long rec_every; /* record points n % rec_every == 0, and the last one */
    int *due;            /* n_slaves flags: slave i steps at the current point */
} Ctx;

static double tm(const Ctx *c, long long n) { return (double)(c->t0_ns + n * c->h_ns) / 1e9; }

int cosim_resolve(const char *path, Slave *s)
{
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) return -1;
    s->doStep = (doStep_t)dlsym(h, "fmi2DoStep");
    s->setReal = (setReal_t)dlsym(h, "fmi2SetReal");
    s->getReal = (getReal_t)dlsym(h, "fmi2GetReal");
    s->setInteger = (setInt_t)dlsym(h, "fmi2SetInteger");
    s->getInteger = (getInt_t)dlsym(h, "fmi2GetInteger");
    s->setBoolean = (setInt_t)dlsym(h, "fmi2SetBoolean");
    s->getBoolean = (getInt_t)dlsym(h, "fmi2GetBoolean");
    if (!s->doStep || !s->setReal || !s->getReal || !s->setInteger || !s->getInteger
        || !s->setBoolean || !s->getBoolean) return -2;
    return 0;
}

static int fail(Ctx *c, int kind, int slave, int status, long long n, int op, int pos, const char *func)
{
    c->err_kind = kind; c->err_slave = slave; c->err_status = status;
    c->err_step = n; c->err_op = op; c->err_pos = pos; c->err_func = func;
    return -1;
}

static int get_values(Ctx *c, const Slave *s, const Op *o, int *slots, long long n, int oi)
{
    int st, i;
    if (o->type == T_REAL) {
        st = s->getReal(s->instance, o->vrs, (size_t)o->n, c->scratch);
        if (st > 1) return fail(c, ERR_STATUS, o->slave, st, n, oi, 0, "fmi2GetReal");
        for (i = 0; i < o->n; i++) {
            double v = c->scratch[i];
            if (!isfinite(v)) return fail(c, ERR_NONFINITE, o->slave, 0, n, oi, i, "fmi2GetReal");
            c->buf[slots[i]] = v;
        }
    } else {
        st = (o->type == T_INT ? s->getInteger : s->getBoolean)(s->instance, o->vrs, (size_t)o->n, c->iscratch);
        if (st > 1) return fail(c, ERR_STATUS, o->slave, st, n, oi, 0,
                                o->type == T_INT ? "fmi2GetInteger" : "fmi2GetBoolean");
        for (i = 0; i < o->n; i++) c->buf[slots[i]] = (double)c->iscratch[i];
    }
    return 0;
}

static int set_values(Ctx *c, const Slave *s, const Op *o, long long n, int oi)
{
    int st, i;
    if (o->type == T_REAL) {
        for (i = 0; i < o->n; i++) {
            double v = c->buf[o->idx[i]];
            if (o->factor) v = v * o->factor[i] + o->offset[i];
            c->scratch[i] = v;
        }
        st = s->setReal(s->instance, o->vrs, (size_t)o->n, c->scratch);
        if (st > 1) return fail(c, ERR_STATUS, o->slave, st, n, oi, 0, "fmi2SetReal");
    } else {
        for (i = 0; i < o->n; i++) {
            double v = c->buf[o->idx[i]];
            if (o->factor) v = v * o->factor[i] + o->offset[i];
            c->iscratch[i] = o->type == T_BOOL ? (v != 0.0) : (int)v;
        }
        st = (o->type == T_INT ? s->setInteger : s->setBoolean)(s->instance, o->vrs, (size_t)o->n, c->iscratch);
        if (st > 1) return fail(c, ERR_STATUS, o->slave, st, n, oi, 0,
                                o->type == T_INT ? "fmi2SetInteger" : "fmi2SetBoolean");
    }
    return 0;
}

static int apply_event(Ctx *c, const Event *e, long long n)
{
    const Slave *s = &c->slaves[e->slave];
    int st;
    if (e->kind == EV_PATCH) {
        c->buf[e->slot] = e->value;
        c->ops[e->op].idx[e->pos] = e->slot;
        return 0;
    }
    if (e->type == T_REAL) {
        st = s->setReal(s->instance, &e->vr, 1, &e->value);
    } else {
        int iv = e->type == T_BOOL ? (e->value != 0.0) : (int)e->value;
        st = (e->type == T_INT ? s->setInteger : s->setBoolean)(s->instance, &e->vr, 1, &iv);
    }
    if (st > 1) return fail(c, ERR_STATUS, e->slave, st, n, -1, 0, "fmi2Set (override)");
    return 0;
}

/* Run communication points n_begin .. n_end-1; writes one row per recorded
 * point into out (n_rec doubles each).  Returns the number of rows written, or
 * -1 - rows on error (details in the ctx err_* fields). */
long long cosim_run(Ctx *c, long long n_begin, long long n_end, double *out)
{
    long long n, rows = 0;
    unsigned iteration = 0;
    for (n = n_begin; n < n_end; n++) {
        int i;
        for (i = 0; i < c->n_slaves; i++) c->due[i] = (n % c->slaves[i].k) == 0;
        while (c->next_event < c->n_events && c->events[c->next_event].step <= n) {
            if (apply_event(c, &c->events[c->next_event], n)) return -1 - rows;
            c->next_event++;
        }
        for (i = 0; i < c->n_ops; i++) {
            const Op *o = &c->ops[i];
            const Slave *s;
            int due;
            if (o->kind == OP_ITER_BEGIN) {
                int j;
                for (j = 0; j < o->n; j++) c->buf[o->held[j]] = c->buf[o->idx[j]];
                iteration = 0;
                continue;
            }
            if (o->kind == OP_ITER_END) {
                int j, converged = 1;
                for (j = 0; j < o->n; j++) {
                    double y = c->buf[o->idx[j]];
                    if (!(fabs(y - c->buf[o->held[j]]) <= o->factor[0] * (1.0 + fabs(y)))) { converged = 0; break; }
                }
                if (converged) continue;
                if (++iteration >= o->vrs[0]) return fail(c, ERR_LOOP, 0, 0, n, i, 0, "loop"), -1 - rows;
                for (j = 0; j < o->n; j++) c->buf[o->held[j]] = c->buf[o->idx[j]];
                i = o->slave; /* the loop's ops follow its ITER_BEGIN */
                continue;
            }
            s = &c->slaves[o->slave];
            due = c->due[o->slave];
            if (o->kind == OP_SET) {
                if (due && set_values(c, s, o, n, i)) return -1 - rows;
            } else if (o->kind == OP_GET) {
                if (due && get_values(c, s, o, o->idx, n, i)) return -1 - rows;
            } else {
                if (due) {
                    if (get_values(c, s, o, o->idx, n, i)) return -1 - rows;
                } else {
                    int j;
                    for (j = 0; j < o->n; j++) c->buf[o->idx[j]] = c->buf[o->held[j]];
                }
            }
        }
        if (n % c->rec_every == 0 || n == c->n_total) {
            double *row = out + rows * c->n_rec;
            for (i = 0; i < c->n_rec; i++) row[i] = c->buf[c->rec[i]];
            rows++;
        }
        if (n >= c->n_total) continue;
        for (i = 0; i < c->n_slaves; i++) {
            const Slave *s = &c->slaves[i];
            if (c->due[i]) {
                long long m = n + s->k < c->n_total ? n + s->k : c->n_total;
                double t = tm(c, n), h = tm(c, m) - t;
                int st;
                if (c->timing) {
                    struct timespec a, b;
                    long long d;
                    clock_gettime(CLOCK_MONOTONIC, &a);
                    st = s->doStep(s->instance, t, h, 1);
                    clock_gettime(CLOCK_MONOTONIC, &b);
                    d = (long long)(b.tv_sec - a.tv_sec) * 1000000000LL + (b.tv_nsec - a.tv_nsec);
                    c->t_sum[i] += d; c->t_count[i]++;
                    if (d > c->t_max[i]) c->t_max[i] = d;
                } else {
                    st = s->doStep(s->instance, t, h, 1);
                }
                if (st > 1) { fail(c, ERR_STATUS, i, st, n, -1, 0, "fmi2DoStep"); return -1 - rows; }
            }
        }
    }
    return rows;
}

/* ---- FMU logger (fmi2CallbackLogger): formats varargs into a ring buffer ---- */
#define LOG_SIZE 65536
static char log_buf[LOG_SIZE];
static size_t log_len = 0;
static const char *status_names[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};

void cosim_logger(void *env, const char *instance, int status, const char *category, const char *fmt, ...)
{
    char line[1024];
    int k;
    va_list ap;
    (void)env;
    k = snprintf(line, sizeof line, "[%s] %s %s: ", instance ? instance : "?",
                 (status >= 0 && status < 6) ? status_names[status] : "?", category ? category : "");
    if (k < 0) return;
    if ((size_t)k >= sizeof line) k = (int)sizeof line - 1;
    va_start(ap, fmt);
    vsnprintf(line + k, sizeof line - (size_t)k, fmt ? fmt : "", ap);
    va_end(ap);
    k = (int)strlen(line);
    if (log_len + (size_t)k + 2 > LOG_SIZE) { /* drop the older half */
        size_t keep = log_len / 2;
        memmove(log_buf, log_buf + log_len - keep, keep);
        log_len = keep;
    }
    memcpy(log_buf + log_len, line, (size_t)k);
    log_len += (size_t)k;
    log_buf[log_len++] = '\n';
    log_buf[log_len] = 0;
}

/* Copy the log (newest last) into dst; returns its length. */
size_t cosim_log_fetch(char *dst, size_t cap)
{
    size_t n = log_len < cap - 1 ? log_len : cap - 1;
    memcpy(dst, log_buf + log_len - n, n);
    dst[n] = 0;
    return n;
}

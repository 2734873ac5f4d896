/* armcosim native stepping core.
 *
 * Runs the fixed-step master loop over FMI 2 co-simulation slaves without any
 * Python per step.  Python builds the schedule (see cosim/algorithm.py) and
 * passes it here as plain arrays whose layout is generated, with the op kinds
 * and error codes, from cosim/native/abi.py (core_abi.h); the semantics are
 * exactly those of the pure-Python loop in cosim/execution.py (same calls,
 * same order, same values).
 *
 * Per communication point n (t_n = (t0_ns + n*h_ns) / 1e9):
 *   1. apply events scheduled at n (parameter sets, input overrides);
 *   2. run the ops in order; an op of a slave not due at n (n % k != 0) is
 *      skipped, except a PREFETCH op, which then copies the held value;
 *   3. record the row (values at t_n) if n % rec_every == 0 or n is the last;
 *   4. if n < n_total: doStep every due slave over min(k, n_total-n) base steps.
 * With ctx.timing, the time inside each slave's fmi2 calls (its gets and sets
 * at the point, then its doStep) is added up per communication step of it,
 * less the clock's own cost per reading (cosim_clock_cost).
 *
 * The caller resolves the slaves' fmi2 functions and passes their pointers;
 * cosim_check validates every index and capacity of a context once, before
 * cosim_run trusts them. The FMU logger writes into the Log its
 * componentEnvironment points at: one per run, so runs in several threads
 * never share (or race on) a buffer.
 */
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "core_abi.h"

#if defined(__GNUC__)
#define PRINTF_LIKE(f, a) __attribute__((format(printf, f, a)))
#else
#define PRINTF_LIKE(f, a)
#endif

static double tm(const Ctx *c, long long n) { return (double)(c->t0_ns + n * c->h_ns) / 1e9; }

/* ---- timing: the time inside each slave's fmi2 calls ------------------------ */

static long long clock_ns(void)
{
    struct timespec a;
    clock_gettime(CLOCK_MONOTONIC, &a);
    return (long long)a.tv_sec * 1000000000LL + a.tv_nsec;
}

/* The cost of one clock reading (the least of many back-to-back pairs): a
 * timed call's interval holds about one reading, which is taken off. */
long long cosim_clock_cost(void)
{
    long long best = -1, a, b;
    int i;
    for (i = 0; i < 2000; i++) {
        a = clock_ns();
        b = clock_ns();
        if (best < 0 || b - a < best) best = b - a;
    }
    return best;
}

/* Add the call that ran from a to now to slave i's current point; returns now. */
static long long charge(Ctx *c, int i, long long a)
{
    long long b = clock_ns(), d = b - a - c->clock_ns;
    c->t_cur[i] += d > 0 ? d : 0;
    return b;
}

int cosim_abi_version(void) { return COSIM_ABI_VERSION; }

/* Copies the struct layout (sizes and offsets, see abi.py) into out; returns its length. */
size_t cosim_abi_layout(size_t *out, size_t cap)
{
    size_t i;
    for (i = 0; i < COSIM_LAYOUT_SIZE && i < cap; i++) out[i] = COSIM_LAYOUT[i];
    return COSIM_LAYOUT_SIZE;
}

int cosim_fmi3_doStep(void *p, double t, double h, int no_set_prior);

/* The FMI 3 spelling of the fmi2 function an op called, for a slave stepped through the FMI 3 adapters. */
static const char *api_name(const Ctx *c, int slave, const char *func)
{
    static const char *const names[][2] = {
        {"fmi2DoStep", "fmi3DoStep"}, {"fmi2GetReal", "fmi3GetFloat64"}, {"fmi2SetReal", "fmi3SetFloat64"},
        {"fmi2GetInteger", "fmi3GetInt32"}, {"fmi2SetInteger", "fmi3SetInt32"},
        {"fmi2GetBoolean", "fmi3GetBoolean"}, {"fmi2SetBoolean", "fmi3SetBoolean"},
        {"fmi2SetInteger (override)", "fmi3SetInt32 (override)"}, {"fmi2Set (override)", "fmi3Set (override)"}};
    size_t i;
    if (slave < 0 || slave >= c->n_slaves || !c->slaves || c->slaves[slave].doStep != cosim_fmi3_doStep) return func;
    for (i = 0; i < sizeof names / sizeof names[0]; i++)
        if (strcmp(func, names[i][0]) == 0) return names[i][1];
    return func;
}

static int fail(Ctx *c, int code, int slave, int status, long long n, int op, int pos, const char *func)
{
    func = api_name(c, slave, func);
    c->err_code = code; c->err_slave = slave; c->err_status = status;
    c->err_step = n; c->err_op = op; c->err_pos = pos; c->err_func = func;
    return -1;
}

/* ---- validation of a context, once before running ------------------------- */

static int slot_ok(const Ctx *c, int s) { return s >= 0 && s < c->n_slots; }

static int slots_ok(const Ctx *c, const int *slots, int n)
{
    int i;
    if (n > 0 && !slots) return 0;
    for (i = 0; i < n; i++)
        if (!slot_ok(c, slots[i])) return 0;
    return 1;
}

static int bad_index(Ctx *c, int op, int pos, const char *what)
{
    c->err_value = 0.0;
    return fail(c, ERR_INDEX, -1, 0, 0, op, pos, what);
}

/* 0 if every index and capacity of c is within bounds, else -1 (err_* say which). */
int cosim_check(Ctx *c)
{
    int i;
    c->err_code = ERR_NONE;
    if (c->n_slaves < 0 || c->n_ops < 0 || c->n_slots < 0 || c->n_rec < 0 || c->n_events < 0 || c->width < 0)
        return bad_index(c, -1, 0, "a negative count");
    if ((c->n_slaves && (!c->slaves || !c->due || !c->t_sum || !c->t_step || !c->t_max || !c->t_count || !c->t_cur))
        || (c->n_ops && !c->ops)
        || (c->n_slots && !c->buf) || (c->n_events && !c->events) || !c->scratch || !c->iscratch)
        return bad_index(c, -1, 0, "a NULL array");
    if (c->h_ns <= 0 || c->n_total < 0 || c->rec_every < 1)
        return bad_index(c, -1, 0, "the time grid");
    if (c->t0_ns > 0 ? c->n_total > (LLONG_MAX - c->t0_ns) / c->h_ns : c->n_total > LLONG_MAX / c->h_ns)
        return bad_index(c, -1, 0, "the time grid (nanoseconds overflow)");
    for (i = 0; i < c->n_slaves; i++) {
        const Slave *s = &c->slaves[i];
        if (!s->instance || s->k < 1 || !s->doStep || !s->setReal || !s->getReal || !s->setInteger
            || !s->getInteger || !s->setBoolean || !s->getBoolean)
            return bad_index(c, -1, i, "a slave (instance, k or fmi2 function)");
    }
    for (i = 0; i < c->n_ops; i++) {
        const Op *o = &c->ops[i];
        if (o->n < 0) return bad_index(c, i, 0, "an op's count");
        if (o->kind == OP_ITER_BEGIN || o->kind == OP_ITER_END) {
            if (!slots_ok(c, o->idx, o->n) || !slots_ok(c, o->held, o->n))
                return bad_index(c, i, 0, "a loop's slots");
            if (o->kind == OP_ITER_END && (o->begin < 0 || o->begin >= i || c->ops[o->begin].kind != OP_ITER_BEGIN
                                           || o->max_iter < 1))
                return bad_index(c, i, 0, "a loop's begin or iteration limit");
            continue;
        }
        if (o->kind != OP_SET && o->kind != OP_GET && o->kind != OP_PREFETCH)
            return bad_index(c, i, 0, "an op kind");
        if (o->slave < 0 || o->slave >= c->n_slaves) return bad_index(c, i, 0, "an op's slave");
        if (o->type != T_REAL && o->type != T_INT && o->type != T_BOOL) return bad_index(c, i, 0, "an op's type");
        if (o->n > c->width) return bad_index(c, i, 0, "an op wider than the scratch buffers");
        if (o->n && !o->vrs) return bad_index(c, i, 0, "an op's value references");
        if (!slots_ok(c, o->idx, o->n)) return bad_index(c, i, 0, "an op's slots");
        if (o->kind == OP_PREFETCH && !slots_ok(c, o->held, o->n)) return bad_index(c, i, 0, "a prefetch's slots");
        if ((o->factor == NULL) != (o->offset == NULL)) return bad_index(c, i, 0, "a transformation");
    }
    if (!slots_ok(c, c->rec, c->n_rec)) return bad_index(c, -1, 0, "a recorded slot");
    for (i = 0; i < c->n_events; i++) {
        const Event *e = &c->events[i];
        if (i > 0 && e->step < c->events[i - 1].step) return bad_index(c, i, 0, "the event order");
        if (e->slave < 0 || e->slave >= c->n_slaves) return bad_index(c, i, 0, "an event's slave");
        if (e->type != T_REAL && e->type != T_INT && e->type != T_BOOL) return bad_index(c, i, 0, "an event's type");
        if (e->kind == EV_PATCH) {
            if (e->op < 0 || e->op >= c->n_ops || c->ops[e->op].kind != OP_SET || e->pos < 0
                || e->pos >= c->ops[e->op].n || !slot_ok(c, e->slot))
                return bad_index(c, i, 0, "an override's op, position or slot");
        } else if (e->kind != EV_SET) {
            return bad_index(c, i, 0, "an event kind");
        }
    }
    if (c->next_event < 0 || c->next_event > c->n_events) return bad_index(c, -1, 0, "the next event");
    return 0;
}

/* ---- the loop --------------------------------------------------------------- */

/* check: refuse a non-finite Real (not in initialization mode, where values are provisional) */
static int get_values(Ctx *c, const Slave *s, const Op *o, long long n, int oi, int check)
{
    int st, i;
    if (o->type == T_REAL) {
        st = s->getReal(s->instance, o->vrs, (size_t)o->n, c->scratch);
        if (st > 1) return fail(c, ERR_STATUS, o->slave, st, n, oi, 0, "fmi2GetReal");
        for (i = 0; i < o->n; i++) {
            double v = c->scratch[i];
            if (check && !isfinite(v)) {
                c->err_value = v;
                return fail(c, ERR_NONFINITE, o->slave, 0, n, oi, i, "fmi2GetReal");
            }
            c->buf[o->idx[i]] = v;
        }
    } else {
        st = (o->type == T_INT ? s->getInteger : s->getBoolean)(s->instance, o->vrs, (size_t)o->n, c->iscratch);
        if (st > 1) return fail(c, ERR_STATUS, o->slave, st, n, oi, 0,
                                o->type == T_INT ? "fmi2GetInteger" : "fmi2GetBoolean");
        for (i = 0; i < o->n; i++) c->buf[o->idx[i]] = (double)c->iscratch[i];
    }
    return 0;
}

/* A double for an fmi2Integer: truncated toward zero, refused outside int's range. */
static int to_int(Ctx *c, double v, int *out)
{
    if (!(v > (double)INT_MIN - 1.0 && v < (double)INT_MAX + 1.0)) {
        c->err_value = v;
        return -1;
    }
    *out = (int)v;
    return 0;
}

/* finite_only (initialization mode): a Real set passes on only its finite values, with their
 * value references gathered in iscratch (unused by a Real set otherwise); an input whose source
 * is not finite yet keeps its start value, the FMU reports its own problem when leaving
 * initialization mode */
static int set_values(Ctx *c, const Slave *s, const Op *o, long long n, int oi, int finite_only)
{
    int st, i;
    if (o->type == T_REAL) {
        unsigned int *kept = (unsigned int *)c->iscratch;
        int m = 0;
        for (i = 0; i < o->n; i++) {
            double v = c->buf[o->idx[i]];
            if (finite_only) {
                if (!isfinite(v)) continue;
                kept[m] = o->vrs[i];
            }
            if (o->factor) v = v * o->factor[i] + o->offset[i];
            c->scratch[m++] = v;
        }
        if (m == 0 && o->n > 0) return 0;   /* (finite_only, none finite: nothing to set) */
        st = s->setReal(s->instance, finite_only ? kept : o->vrs, (size_t)m, c->scratch);
        if (st > 1) return fail(c, ERR_STATUS, o->slave, st, n, oi, 0, "fmi2SetReal");
    } else {
        for (i = 0; i < o->n; i++) {
            double v = c->buf[o->idx[i]];
            if (o->factor) v = v * o->factor[i] + o->offset[i];
            if (o->type == T_BOOL) c->iscratch[i] = v != 0.0;
            else if (to_int(c, v, &c->iscratch[i])) return fail(c, ERR_RANGE, o->slave, 0, n, oi, i, "fmi2SetInteger");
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
    int st, ei = (int)(e - c->events);
    if (e->kind == EV_PATCH) {
        c->buf[e->slot] = e->value;
        c->ops[e->op].idx[e->pos] = e->slot;
        return 0;
    }
    if (e->type == T_REAL) {
        st = s->setReal(s->instance, &e->vr, 1, &e->value);
    } else {
        int iv = e->value != 0.0;
        if (e->type == T_INT && to_int(c, e->value, &iv)) return fail(c, ERR_RANGE, e->slave, 0, n, -1, ei, "fmi2SetInteger (override)");
        st = (e->type == T_INT ? s->setInteger : s->setBoolean)(s->instance, &e->vr, 1, &iv);
    }
    if (st > 1) return fail(c, ERR_STATUS, e->slave, st, n, -1, ei, "fmi2Set (override)");
    return 0;
}

/* Fixed-point iteration of a loop: 0 converged, 1 iterate again, -1 failed. */
static int iteration_end(Ctx *c, const Op *o, unsigned *iteration, long long n, int oi)
{
    int j;
    for (j = 0; j < o->n; j++) {
        double y = c->buf[o->idx[j]];
        if (!(fabs(y - c->buf[o->held[j]]) <= o->tol * (1.0 + fabs(y)))) break;
    }
    if (j == o->n) return 0;
    if (++*iteration >= (unsigned)o->max_iter) return fail(c, ERR_LOOP, -1, 0, n, oi, 0, "loop");
    for (j = 0; j < o->n; j++) c->buf[o->held[j]] = c->buf[o->idx[j]];
    return 1;
}

/* An ITER_BEGIN or ITER_END op at index *i: 1 when it is one (handled; *i may go back to the
 * loop's start), 0 for any other op, -1 on error. */
static int iteration_op(Ctx *c, const Op *o, unsigned *iteration, long long n, int *i)
{
    if (o->kind == OP_ITER_BEGIN) {
        int j;
        for (j = 0; j < o->n; j++) c->buf[o->held[j]] = c->buf[o->idx[j]];
        *iteration = 0;
        return 1;
    }
    if (o->kind == OP_ITER_END) {
        int r = iteration_end(c, o, iteration, n, *i);
        if (r < 0) return -1;
        if (r > 0) *i = o->begin; /* the loop's ops follow its ITER_BEGIN */
        return 1;
    }
    return 0;
}

static int step_slave(Ctx *c, int i, long long n)
{
    const Slave *s = &c->slaves[i];
    long long m = n + s->k < c->n_total ? n + s->k : c->n_total;
    double t = tm(c, n), h = tm(c, m) - t;
    int st;
    if (c->timing) {   /* this step: the calls at the point, then doStep */
        long long a = clock_ns(), before = c->t_cur[i];
        st = s->doStep(s->instance, t, h, 1);
        charge(c, i, a);
        c->t_step[i] += c->t_cur[i] - before;
        c->t_sum[i] += c->t_cur[i];
        if (c->t_cur[i] > c->t_max[i]) c->t_max[i] = c->t_cur[i];
        c->t_count[i]++;
        c->t_cur[i] = 0;
    } else {
        st = s->doStep(s->instance, t, h, 1);
    }
    if (st > 1) return fail(c, ERR_STATUS, i, st, n, -1, 0, "fmi2DoStep");
    return 0;
}

/* Run communication points n_begin .. n_end-1 of a context cosim_check
 * accepted; writes one row per recorded point into out (n_rec doubles each,
 * room for out_rows rows).  Returns the number of rows written, or
 * -1 - rows on error (details in the ctx err_* fields). */
long long cosim_run(Ctx *c, long long n_begin, long long n_end, double *out, long long out_rows)
{
    long long n, rows = 0, next_rec;
    unsigned iteration = 0;
    c->err_code = ERR_NONE;
    if (n_begin < 0 || n_end > c->n_total + 1 || n_begin > n_end) {
        bad_index(c, -1, 0, "the range of points");
        return -1;
    }
    /* the next recorded point: a multiple of rec_every (the last point is recorded too) */
    next_rec = (n_begin + c->rec_every - 1) / c->rec_every * c->rec_every;
    for (n = n_begin; n < n_end; n++) {
        int i;
        /* (no division for a slave stepping at the base step: most of them) */
        for (i = 0; i < c->n_slaves; i++) c->due[i] = c->slaves[i].k == 1 || (n % c->slaves[i].k) == 0;
        while (c->next_event < c->n_events && c->events[c->next_event].step <= n) {
            if (apply_event(c, &c->events[c->next_event], n)) return -1 - rows;
            c->next_event++;
        }
        for (i = 0; i < c->n_ops; i++) {
            const Op *o = &c->ops[i];
            int due, it = iteration_op(c, o, &iteration, n, &i);
            if (it < 0) return -1 - rows;
            if (it) continue;
            due = c->due[o->slave];
            if (due) {
                long long a = c->timing ? clock_ns() : 0;
                if (o->kind == OP_SET ? set_values(c, &c->slaves[o->slave], o, n, i, 0)
                                      : get_values(c, &c->slaves[o->slave], o, n, i, 1)) return -1 - rows;
                if (c->timing) charge(c, o->slave, a);
            } else if (o->kind == OP_PREFETCH) {
                int j;
                for (j = 0; j < o->n; j++) c->buf[o->idx[j]] = c->buf[o->held[j]];
            }
        }
        if (n == next_rec || n == c->n_total) {
            double *row;
            if (n == next_rec) next_rec += c->rec_every;
            if (rows >= out_rows) {
                fail(c, ERR_CAPACITY, -1, 0, n, -1, 0, "out");
                return -1 - rows;
            }
            row = out + rows * c->n_rec;
            for (i = 0; i < c->n_rec; i++) row[i] = c->buf[c->rec[i]];
            rows++;
        }
        if (n >= c->n_total) {   /* the last point's calls: no step follows */
            if (c->timing)
                for (i = 0; i < c->n_slaves; i++) { c->t_sum[i] += c->t_cur[i]; c->t_cur[i] = 0; }
            continue;
        }
        for (i = 0; i < c->n_slaves; i++)
            if (c->due[i] && step_slave(c, i, n)) return -1 - rows;
    }
    return rows;
}

/* One pass of every op at point n in initialization mode (cosim.execution.PythonLoop.exchange with
 * init): every op is due, the values got are provisional (not checked), and a Real set passes on
 * only its finite values (set_values).  No timing.  Returns 0, or -1 on error (details in the ctx
 * err_* fields). */
int cosim_exchange_init(Ctx *c, long long n)
{
    unsigned iteration = 0;
    int i;
    c->err_code = ERR_NONE;
    for (i = 0; i < c->n_ops; i++) {
        const Op *o = &c->ops[i];
        const Slave *s = &c->slaves[o->slave];
        int it = iteration_op(c, o, &iteration, n, &i);
        if (it < 0) return -1;
        if (it) continue;
        if (o->kind == OP_SET ? set_values(c, s, o, n, i, 1) : get_values(c, s, o, n, i, 0)) return -1;
    }
    return 0;
}

/* ---- FMU logger (fmi2CallbackLogger): formats varargs into the run's Log ---- */
static const char *status_names[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};

void cosim_logger(void *env, const char *instance, int status, const char *category, const char *fmt, ...)
    PRINTF_LIKE(5, 6);
void cosim_logger(void *env, const char *instance, int status, const char *category, const char *fmt, ...)
{
    Log *log = (Log *)env;
    char line[1024];
    size_t k;
    int w;
    va_list ap;
    if (!log || !log->buf || log->cap < 4) return;
    w = snprintf(line, sizeof line, "[%s] %s %s: ", instance ? instance : "?",
                 (status >= 0 && status < 6) ? status_names[status] : "?", category ? category : "");
    if (w < 0) return;
    k = (size_t)w >= sizeof line ? sizeof line - 1 : (size_t)w;
    if (fmt) {
        va_start(ap, fmt);
        vsnprintf(line + k, sizeof line - k, fmt, ap);
        va_end(ap);
    }
    k = strlen(line);
    if (k > log->cap - 2) k = log->cap - 2;
    if (log->len + k + 2 > log->cap) { /* drop the older half */
        size_t keep = log->len / 2 < log->cap - k - 2 ? log->len / 2 : 0;
        memmove(log->buf, log->buf + log->len - keep, keep);
        log->len = keep;
    }
    memcpy(log->buf + log->len, line, k);
    log->len += k;
    log->buf[log->len++] = '\n';
    log->buf[log->len] = 0;
}

/* ---- FMI 3 co-simulation slaves behind fmi2-shaped functions ----------------
 *
 * A Slave whose instance is an Fmi3Instance and whose functions are these
 * steps exactly like an FMI 2 one: the loop above never knows. Booleans
 * travel as int in the loop's buffers and as C bool in FMI 3; they are
 * converted in chunks. The instance is made with eventModeUsed = false, so
 * fmi3DoStep never returns early; a request to terminate is not an error
 * (the FMI 2 loop has no such request either) and is ignored. */
#define FMI3_CHUNK 64

int cosim_fmi3_doStep(void *p, double t, double h, int no_set_prior)
{
    const Fmi3Instance *s = (const Fmi3Instance *)p;
    bool event = false, terminate = false, early = false;
    double last = t;
    return s->doStep(s->instance, t, h, no_set_prior != 0, &event, &terminate, &early, &last);
}

int cosim_fmi3_setReal(void *p, const unsigned *vr, size_t n, const double *v)
{
    const Fmi3Instance *s = (const Fmi3Instance *)p;
    return s->setFloat64(s->instance, vr, n, v, n);
}

int cosim_fmi3_getReal(void *p, const unsigned *vr, size_t n, double *v)
{
    const Fmi3Instance *s = (const Fmi3Instance *)p;
    return s->getFloat64(s->instance, vr, n, v, n);
}

int cosim_fmi3_setInteger(void *p, const unsigned *vr, size_t n, const int *v)
{
    const Fmi3Instance *s = (const Fmi3Instance *)p;
    return s->setInt32(s->instance, vr, n, v, n);
}

int cosim_fmi3_getInteger(void *p, const unsigned *vr, size_t n, int *v)
{
    const Fmi3Instance *s = (const Fmi3Instance *)p;
    return s->getInt32(s->instance, vr, n, v, n);
}

/* Booleans between the loop's ints and FMI 3's bools, a chunk at a time. */
static int fmi3_booleans(const Fmi3Instance *s, const unsigned *vr, size_t n, int *v, int set)
{
    bool b[FMI3_CHUNK];
    size_t done = 0, k, i;
    int st, worst = 0;
    do {
        k = n - done > FMI3_CHUNK ? FMI3_CHUNK : n - done;
        if (set)
            for (i = 0; i < k; i++) b[i] = v[done + i] != 0;
        st = set ? s->setBoolean(s->instance, n ? vr + done : vr, k, b, k)
                 : s->getBoolean(s->instance, n ? vr + done : vr, k, b, k);
        if (st > worst) worst = st;
        if (st > 1) return st;
        if (!set)
            for (i = 0; i < k; i++) v[done + i] = b[i] ? 1 : 0;
        done += k;
    } while (done < n);
    return worst;
}

int cosim_fmi3_setBoolean(void *p, const unsigned *vr, size_t n, const int *v)
{
    return fmi3_booleans((const Fmi3Instance *)p, vr, n, (int *)v, 1);   /* only read when set */
}

int cosim_fmi3_getBoolean(void *p, const unsigned *vr, size_t n, int *v)
{
    return fmi3_booleans((const Fmi3Instance *)p, vr, n, v, 0);
}

/* fmi3LogMessageCallback: the message into the run's Log, after the instance's name. */
void cosim_fmi3_logger(void *env, int status, const char *category, const char *message)
{
    const Fmi3Instance *s = (const Fmi3Instance *)env;
    if (s) cosim_logger(s->log, s->name, status, category, "%s", message ? message : "");
}

/* The block-facing core shared by the FMI 2 and FMI 3 layers: see instance.h.
 *
 * Sampled blocks (NZ > 0): sample k falls at t_k = t_start + k * Ts. At a
 * communication point that is a sample instant the outputs already reflect
 * update(t_k, ...) computed from the inputs set at t_k; the update is
 * committed when a step leaves t_k. Sample instants strictly inside a
 * communication step use the inputs held from its start (unless the FMI 3
 * importer asked for event mode with early return: then a step ends at each
 * sample instant, see do_step).
 *
 * Bounded steps: one step takes at most MAX_SUBSTEPS RK4 substeps and
 * MAX_SAMPLES sample instants, never goes past a stop time given at setup,
 * and never takes a step the time variable cannot resolve; such a step is
 * refused with an error before anything changes.
 *
 * Failures: an illegal call or argument returns Error and leaves the instance
 * as it was; a state that turns NaN or Inf during a step returns Discard and
 * leaves the instance in StepFailed (the last successful time says how far it
 * got); a failed initialization check or a failing model function returns
 * Error and enters the error state.
 *
 * Messages are data: check messages are stored as text pieces with the
 * numbers put between them, never passed to printf as a format.
 */
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define ARMCOSIM_DEFINE_TABLES
#include "instance.h"

/* Most work one step may do (a few seconds at most); longer steps are refused. */
#define MAX_SUBSTEPS 1e7
#define MAX_SAMPLES 1e7
/* A communication point must continue the last one within this (libcosim's times wobble). */
#define TIME_TOL(t) (1e-9 * (1.0 + fabs(t)))

/* Every FMU state this FMU hands out (and every serialized one) starts with a
 * tag, checked before the state is used: another FMU's state, or bytes that
 * are not a state at all, are refused instead of copied. */
#define STATE_MAGIC 0x41524D43u /* "ARMC" */
#define TOKEN_SIZE 40
typedef struct {
    unsigned int magic;
    unsigned int size;     /* sizeof(Snapshot) of the FMU that made it */
    char token[TOKEN_SIZE];
} StateTag;

typedef struct {
    StateTag tag;
    Snapshot s;
} StoredState;


static const char *state_name(int s) {
    switch (s) {
    case StartAndEnd: return "StartAndEnd";
    case Instantiated: return "Instantiated";
    case InitializationMode: return "InitializationMode";
    case EventMode: return "EventMode";
    case ContinuousTimeMode: return "ContinuousTimeMode";
    case StepComplete: return "StepComplete";
    case StepFailed: return "StepFailed";
    case Terminated: return "Terminated";
    case ErrorState: return "Error";
    default: return "unknown";
    }
}

/* Log through the environment's logger. The message is formatted here and
 * '%' escaped, since some loggers (e.g. Python callbacks) print it verbatim
 * and others format it again. */
void log_message(Instance *c, Status status, const char *fmt, ...) {
    char buf[1024], esc[2048];
    size_t i, j;
    va_list ap;
    if (!c || !c->log) return;
    if (status == StatusOK && !c->logging) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    for (i = 0, j = 0; buf[i] && j < sizeof esc - 2; i++) {
        if (buf[i] == '%') esc[j++] = '%';
        esc[j++] = buf[i];
    }
    esc[j] = '\0';
    c->log(c->log_env, c->instance_name ? c->instance_name : "?", status, esc);
}


static void describe_mask(int mask, char *out, size_t n) {
    int bit, first = 1;
    out[0] = '\0';
    for (bit = 1; bit <= ErrorState; bit <<= 1) {
        if (mask & bit) {
            strncat(out, first ? "" : " or ", n - strlen(out) - 1);
            strncat(out, state_name(bit), n - strlen(out) - 1);
            first = 0;
        }
    }
}

/* The gate at the top of every entry point. */
int not_allowed(Instance *c, const char *function, int mask) {
    char expected[256];
    if (!c) return 1;
    if (c->s.state & mask) return 0;
    describe_mask(mask, expected, sizeof expected);
    log_message(c, StatusError, "%s: expected state %s but was %s", function, expected, state_name(c->s.state));
    return 1;
}


/* ---- evaluation of the generated functions -------------------------------- */

typedef int (*casadi_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

/* A generated function returned non-zero: the instance cannot be trusted any more. */
static Status model_failed(Instance *c, const char *function, const char *model_function) {
    c->s.state = ErrorState;
    return FAIL(c, "%s: model function %s failed", function, model_function);
}

/* f(args) -> res with the instance's work memory. */
static int eval(Instance *c, casadi_fn f, int n_arg, const double *const *args, int n_res, double *const *res) {
    int i;
    for (i = 0; i < n_arg; i++) c->arg[i] = args[i];
    for (i = 0; i < n_res; i++) c->res[i] = res[i];
    return f(c->arg, c->res, c->iw, c->w, 0);
}

/* f(t, x, z, u, p, w) -> (r0[, r1]): the signature of most generated functions. */
static int eval_at(Instance *c, casadi_fn f, double t, const double *x, const double *z, double *r0, double *r1) {
    const double *args[6];
    double *res[2];
    args[0] = &t; args[1] = x; args[2] = z; args[3] = c->s.u; args[4] = c->s.p; args[5] = c->derived;
    res[0] = r0; res[1] = r1;
    return eval(c, f, 6, args, r1 ? 2 : 1, res);
}

static double sample_period(const Instance *c) {
    return SAMPLE_PERIOD_INDEX >= 0 ? c->s.p[SAMPLE_PERIOD_INDEX >= 0 ? SAMPLE_PERIOD_INDEX : 0] : 0.0;
}

static double solver_step(const Instance *c) {
    return SOLVER_STEP_INDEX >= 0 ? c->s.p[SOLVER_STEP_INDEX >= 0 ? SOLVER_STEP_INDEX : 0] : 1e-3;
}

static double next_sample_time(const Instance *c) {
    return c->s.start_time + c->s.n_samples * sample_period(c);
}

static int sample_due(const Instance *c) {
    double ts = sample_period(c);
    return NZ > 0 && fabs(c->s.time - next_sample_time(c)) <= 1e-6 * ts;
}

/* What is up to date (c->valid). Setting a parameter clears every bit; a
 * state, the time or a step everything but VALID_W; an input that changes
 * VALID_Y1, VALID_XDOT and VALID_ZEVAL (the NY0 outputs do not depend on
 * the inputs, even through an update: fmu/codegen.py sorts them so), and in
 * initialization mode everything but VALID_W (the initial states may depend
 * on the inputs). */
#define VALID_W 1       /* derived */
#define VALID_Y0 2      /* y[0 .. NY0-1] */
#define VALID_Y1 4      /* y[NY0 .. NY-1] */
#define VALID_XDOT 8    /* xdot at (time, x, z or z_eval, u) */
#define VALID_ZEVAL 16  /* z_eval: the update at this sample instant with these inputs */
#define VALID_INIT 32   /* initialization mode: x, z initialized from these parameters and inputs */
#define VALID_OUTPUTS (VALID_Y0 | VALID_Y1)

static int initialize_states(Instance *c) {
    double x[NX_A], z[NZ_A];
    memset(x, 0, sizeof x);
    memset(z, 0, sizeof z);
    return eval_at(c, mdl_initial, c->s.time, x, z, c->s.x, c->s.z);
}

#if NZ > 0
/* The update at the sample instant tk and the outputs at the current time, into z_eval and y. */
static int sample(Instance *c, double tk) {
    const double *args[7];
    double *res[2], t = c->s.time;
    args[0] = &t; args[1] = &tk; args[2] = c->s.x; args[3] = c->s.z; args[4] = c->s.u; args[5] = c->s.p;
    args[6] = c->derived;
    res[0] = c->z_eval; res[1] = c->y;
    return eval(c, mdl_sample, 7, args, 2, res);
}
#endif

/* Bring the parts in `need` (VALID_* bits) up to date; everything is computed
 * once per change and only when asked for (co-simulation reads the outputs
 * every step, derivatives rarely). Returns NULL, or the name of the model
 * function that failed. */
static const char *compute(Instance *c, int need) {
    if (!(c->valid & VALID_W)) {
        const double *args[1];
        double *res[1];
        args[0] = c->s.p; res[0] = c->derived;
        if (eval(c, mdl_derived, 1, args, 1, res)) return "mdl_derived";
        c->valid |= VALID_W;
    }
    if (c->s.state == InitializationMode && !(c->valid & VALID_INIT)) {
        if (initialize_states(c)) return "mdl_initial";
        c->valid |= VALID_INIT;
    }
    if ((c->valid & need) == need) return NULL;
#if NZ > 0
    if (sample_due(c)) {
        if (!(c->valid & VALID_ZEVAL)) {   /* the update and every output at the instant, in one call */
            if (sample(c, next_sample_time(c))) return "mdl_sample";
            c->valid |= VALID_ZEVAL | VALID_OUTPUTS;
        }
#if NX > 0
        if ((need & VALID_XDOT) && !(c->valid & VALID_XDOT)) {
            if (eval_at(c, mdl_derivatives, c->s.time, c->s.x, c->z_eval, c->xdot, NULL)) return "mdl_derivatives";
            c->valid |= VALID_XDOT;
        }
#endif
        return NULL;
    }
#endif
#if NY0 > 0
    if ((need & VALID_Y0) && !(c->valid & VALID_Y0)) {
        if (eval_at(c, mdl_out0, c->s.time, c->s.x, c->s.z, c->y, NULL)) return "mdl_out0";
        c->valid |= VALID_Y0;
    }
#endif
#if NY1 > 0 || NX > 0
    if ((need & VALID_Y1) && !(c->valid & VALID_Y1)) {
        if (eval_at(c, mdl_out1, c->s.time, c->s.x, c->s.z, c->y + NY0, NX > 0 ? c->xdot : NULL)) return "mdl_out1";
        c->valid |= VALID_Y1 | (NX > 0 ? VALID_XDOT : 0);
    }
#endif
#if NX > 0
    if ((need & VALID_XDOT) && !(c->valid & VALID_XDOT)) {
        if (eval_at(c, mdl_derivatives, c->s.time, c->s.x, c->s.z, c->xdot, NULL)) return "mdl_derivatives";
        c->valid |= VALID_XDOT;
    }
#endif
    return NULL;
}

#define COMPUTE(c, function, need) \
    do { const char *failed_ = compute((c), (need)); \
         if (failed_) return model_failed((c), (function), failed_); } while (0)

/* Commit the sample at t: z_eval when it is up to date (the outputs at this
 * instant were read after the last input change), else the update itself. */
static const char *commit_sample(Instance *c, double t) {
#if NZ > 0
    const char *failed;
    if (!(c->valid & VALID_W) && (failed = compute(c, 0)) != NULL) return failed;
    if (!(c->valid & VALID_ZEVAL) && sample(c, t)) return "mdl_sample";
    memcpy(c->s.z, c->z_eval, sizeof c->z_eval);
    c->valid &= VALID_W;
    c->s.n_samples += 1.0;
#else
    (void)c; (void)t;
#endif
    return NULL;
}

/* One classical RK4 step of size h from (t, x) with inputs held, given its
 * first stage k1 = xdot(t, x): one generated function (mdl_step). */
#if NX > 0
static int rk4(Instance *c, double t, double h, const double *k1) {
    const double *args[8];
    double *res[1];
    args[0] = &t; args[1] = &h; args[2] = c->s.x; args[3] = c->s.z; args[4] = c->s.u; args[5] = c->s.p;
    args[6] = c->derived; args[7] = k1;
    res[0] = c->xs;
    if (eval(c, mdl_step, 8, args, 1, res)) return 1;
    memcpy(c->s.x, c->xs, sizeof c->xs);
    return 0;
}
#endif

static int first_nonfinite(const double *v, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i])) return i;
    return -1;
}

/* Substeps of [t0, t1]: whole steps no longer than solver_step. */
static double substeps(const Instance *c, double t0, double t1) {
    double n = ceil((t1 - t0) / solver_step(c) - 1e-9);
    return n < 1.0 ? 1.0 : n;
}

/* Integrate [t0, t1]. The first stage of the first substep is the xdot the
 * outputs were computed with, when it is up to date at exactly t0 (the same
 * arguments, so the same bits as evaluating it again). A state that turns
 * non-finite stops the step there: StatusDiscard, StepFailed, time at the end
 * of the failing substep. */
static Status integrate(Instance *c, const char *function, double t0, double t1) {
#if NX > 0
    double h;
    long n, k;
    int bad;
    const char *failed;
    if (t1 - t0 <= 0) return StatusOK;
    if ((failed = compute(c, 0)) != NULL) return model_failed(c, function, failed);
    n = (long)substeps(c, t0, t1); /* within MAX_SUBSTEPS: checked by step_refused */
    h = (t1 - t0) / (double)n;
    for (k = 0; k < n; k++) {
        double tk = t0 + (double)k * h;
        const double *k1 = c->xdot;
        if (!(k == 0 && (c->valid & VALID_XDOT) && tk == c->s.time)) {
            if (eval_at(c, mdl_derivatives, tk, c->s.x, c->s.z, c->k1, NULL))
                return model_failed(c, function, "mdl_derivatives");
            k1 = c->k1;
        }
        if (rk4(c, tk, h, k1)) return model_failed(c, function, "mdl_step");
        c->valid &= VALID_W;
        if ((bad = first_nonfinite(c->s.x, NX)) >= 0) {
            c->s.time = tk + h;
            c->s.last_ok_time = tk;
            c->s.state = StepFailed;
            log_message(c, StatusDiscard, "%s: state %s became %s at t = %.17g", function, STATE_NAMES[bad],
                        isnan(c->s.x[bad]) ? "NaN" : "Inf", tk + h);
            return StatusDiscard;
        }
    }
#else
    (void)c; (void)function; (void)t0; (void)t1;
#endif
    return StatusOK;
}

/* Refuse (log, return 1) a step from t to end that cannot be taken in bounded
 * time: too many sample instants or RK4 substeps. */
static int step_refused(Instance *c, const char *function, double t, double end) {
    double samples = 0.0, work;
    if (NZ > 0) {
        double ts = sample_period(c);
        samples = floor((end - next_sample_time(c)) / ts) + 1.0;
        if (samples < 0.0) samples = 0.0;
        if (!(samples <= MAX_SAMPLES)) {
            log_message(c, StatusError,
                        "%s: a step of %g s holds %g sample instants of Ts = %g s, more than the %g one "
                        "%s may take; take shorter communication steps", function, end - t, samples, ts, MAX_SAMPLES,
                        function);
            return 1;
        }
    }
    if (NX > 0) {
        work = substeps(c, t, end) + samples;
        if (!(work <= MAX_SUBSTEPS)) {
            log_message(c, StatusError,
                        "%s: a step of %g s needs %g RK4 substeps of solver_step = %g s, more than the %g "
                        "one %s may take; take shorter communication steps or a larger solver_step",
                        function, end - t, work, solver_step(c), MAX_SUBSTEPS, function);
            return 1;
        }
    }
    return 0;
}

static const VariableInfo *lookup(Instance *c, const char *function, unsigned int vr, VariableType type) {
    const char *const *type_names = c->names->type_names;
    const VariableInfo *v;
    if (vr >= NVR) {
        log_message(c, StatusError, "%s: unknown value reference %u (this FMU has 0..%d)", function, vr, NVR - 1);
        return NULL;
    }
    v = &VARIABLES[vr];
    if (v->type != type) {
        log_message(c, StatusError, "%s: variable %s (value reference %u) is %s, not %s", function, v->name, vr,
                    type_names[v->type], type_names[type]);
        return NULL;
    }
    return v;
}

/* A value reference's code: its VariableType, what reading it needs computed
 * (VALID_* bits) and whether it is an input (settable in any settable state). */
#define CODE_TYPE(code) ((code) & 3)
#define CODE_NEED(code) (((code) >> 2) & 15)
#define CODE_INPUT 64

/* Fill the per-value-reference tables of the fast paths of get_values and set_values. */
static void variable_codes(Instance *c) {
    int r;
    for (r = 0; r < NVR; r++) {
        const VariableInfo *v = &VARIABLES[r];
        int need = v->kind == KIND_OUTPUT ? (v->index < NY0 ? VALID_Y0 : VALID_Y1)
                 : v->kind == KIND_DERIVATIVE ? VALID_XDOT : 0;
        switch (v->kind) {
        case KIND_PARAMETER: c->get_slot[r] = &c->s.p[v->index]; break;
        case KIND_INPUT: c->get_slot[r] = &c->s.u[v->index]; break;
        case KIND_OUTPUT: c->get_slot[r] = &c->y[v->index]; break;
        case KIND_STATE: c->get_slot[r] = &c->s.x[v->index]; break;
        default: c->get_slot[r] = &c->xdot[v->index]; break;
        }
        c->set_slot[r] = v->state >= 0 ? &c->s.x[v->state] : v->kind == KIND_PARAMETER ? &c->s.p[v->index]
                       : v->kind == KIND_INPUT ? &c->s.u[v->index] : NULL;
        c->code[r] = (unsigned char)(v->type | (need << 2) | (v->kind == KIND_INPUT && v->state < 0 ? CODE_INPUT : 0));
    }
}

static Status get_doubles(Instance *c, const char *function, const unsigned int vr[], size_t n,
                             VariableType type, double *out) {
    size_t i;
    int need = 0;
    GATE(function, InitializationMode | AFTER_INIT);
    if (n > 0 && (!vr || !out)) return FAIL(c, "%s: NULL array for %u values", function, (unsigned)n);
    for (i = 0; i < n; i++) {
        unsigned int r = vr[i];
        int code = r < NVR ? c->code[r] : -1;
        if (code < 0 || CODE_TYPE(code) != (int)type) {
            (void)lookup(c, function, r, type);   /* logs why */
            return StatusError;
        }
        need |= code;
    }
    need = CODE_NEED(need);
    COMPUTE(c, function, need);
    for (i = 0; i < n; i++) out[i] = *c->get_slot[vr[i]];
    return StatusOK;
}

/* A finite value for an input of this type: what a master sets at every step (a macro: as
 * a static inline function gcc -O2 spent 7 more instructions per call on it). */
#define FINITE_INPUT(c, vr, type, value) \
    ((vr) < NVR && ((c)->code[(vr)] & (CODE_INPUT | 3)) == (CODE_INPUT | (int)(type)) && isfinite(value))

/* The full rules of set_doubles, for a call that is not all finite inputs. */
static Status set_checked(Instance *c, const char *function, const unsigned int vr[], size_t n,
                          VariableType type, const double *in) {
    size_t i;
    int changed = 0;   /* bit 1: a parameter, 2: a state, 4: an input */
    const VariableInfo *v;
    int before_init = c->s.state & (Instantiated | InitializationMode);
    /* Continuous states are settable by fmiXSetReal in model exchange's event and
     * continuous-time modes, as in FMI 3 and the Reference-FMUs (FMI 2's table is
     * ambiguous there); CasADi's FMU import sets states this way. */
    int states_settable = c->type == ModelExchange && (c->s.state & (EventMode | ContinuousTimeMode));
    for (i = 0; i < n; i++) {
        if (FINITE_INPUT(c, vr[i], type, in[i])) continue;
        if (!(v = lookup(c, function, vr[i], type))) return StatusError;
        if (v->state >= 0 && !states_settable)
            return FAIL(c, "%s: variable %s is not an input or parameter and cannot be set (a continuous state "
                        "is settable in model exchange's event or continuous-time mode only)", function, v->name);
        if (v->state < 0 && v->kind != KIND_PARAMETER && v->kind != KIND_INPUT)
            return FAIL(c, "%s: variable %s is not an input or parameter and cannot be set", function, v->name);
        if (v->kind == KIND_PARAMETER && !before_init && !v->tunable)
            return FAIL(c, "%s: parameter %s is fixed; set it before %s", function,
                        v->name, c->names->exit_init);
        if (!isfinite(in[i]))
            return FAIL(c, "%s: refusing non-finite value for %s", function, v->name);
    }
    for (i = 0; i < n; i++) {   /* a value set again bit for bit changes nothing */
        double *slot = c->set_slot[vr[i]];
        if (memcmp(slot, &in[i], sizeof *slot) != 0) {
            *slot = in[i];
            changed |= (c->code[vr[i]] & CODE_INPUT) ? 4 : VARIABLES[vr[i]].state >= 0 ? 2 : 1;
        }
    }
    if (changed & 1) c->valid = 0;
    else if ((changed & 2) || (changed && c->s.state == InitializationMode)) c->valid &= VALID_W;
    else if (changed) c->valid &= ~(VALID_Y1 | VALID_XDOT | VALID_ZEVAL);
    return StatusOK;
}

/* Every value is checked before any is stored, so a refused call changes nothing. The
 * common call (finite inputs only, a master's every step) takes the short path. */
static Status set_doubles(Instance *c, const char *function, const unsigned int vr[], size_t n,
                             VariableType type, const double *in) {
    size_t i;
    int changed = 0;
    GATE(function, SETTABLE);
    if (n > 0 && (!vr || !in)) return FAIL(c, "%s: NULL array for %u values", function, (unsigned)n);
    for (i = 0; i < n; i++)
        if (!FINITE_INPUT(c, vr[i], type, in[i])) return set_checked(c, function, vr, n, type, in);
    for (i = 0; i < n; i++) {   /* a value set again bit for bit changes nothing */
        double *slot = c->set_slot[vr[i]];
        if (memcmp(slot, &in[i], sizeof *slot) != 0) {
            *slot = in[i];
            changed = 1;
        }
    }
    if (changed) c->valid &= c->s.state == InitializationMode ? VALID_W : ~(VALID_Y1 | VALID_XDOT | VALID_ZEVAL);
    return StatusOK;
}

void instance_reset(Instance *c) {
    memset(&c->s, 0, sizeof c->s);
    memcpy(c->s.p, P_START, sizeof P_START);
    memcpy(c->s.u, U_START, sizeof U_START);
    c->s.state = Instantiated;
    c->valid = 0;
}

/* ---- FMU state -------------------------------------------------------------- */

static void make_tag(StateTag *tag) {
    memset(tag, 0, sizeof *tag);
    tag->magic = STATE_MAGIC;
    tag->size = (unsigned int)sizeof(Snapshot);
    strncpy(tag->token, INSTANTIATION_TOKEN, sizeof tag->token - 1);
}

/* NULL if the tag is this FMU's, else why not. */
static const char *tag_problem(const StateTag *tag) {
    if (tag->magic != STATE_MAGIC) return "is not an FMU state made by this FMU";
    if (tag->size != sizeof(Snapshot) || strncmp(tag->token, INSTANTIATION_TOKEN, sizeof tag->token) != 0)
        return "belongs to another FMU (its GUID differs)";
    return NULL;
}

static int all_finite(const double *v, int n) { return first_nonfinite(v, n) < 0; }

/* NULL if the snapshot is one this instance could have been in, else why not
 * (a forged or corrupted state must not take the instance anywhere else). */
static const char *snapshot_problem(const Instance *c, const Snapshot *s) {
    int reachable = c->type == CoSimulation
                        ? (Instantiated | InitializationMode | StepComplete | StepFailed | Terminated | ErrorState
                           | (c->event_mode_used ? EventMode : 0))
                        : (Instantiated | InitializationMode | EventMode | ContinuousTimeMode | Terminated | ErrorState);
    int failed = s->state & (StepFailed | ErrorState);
    if (!(s->state & reachable) || (s->state & (s->state - 1)))
        return c->type == CoSimulation ? "holds an instance state a co-simulation instance cannot be in"
                                           : "holds an instance state a model-exchange instance cannot be in";
    if (!isfinite(s->time) || !isfinite(s->start_time) || !isfinite(s->last_ok_time) || !isfinite(s->stop_time))
        return "holds a time that is not finite";
    if (s->stop_defined != 0 && s->stop_defined != 1) return "holds a corrupt stop-time flag";
    if (!(s->n_samples >= 0.0 && s->n_samples <= 9007199254740992.0 && floor(s->n_samples) == s->n_samples))
        return "holds a sample count that is not a whole number";
    if (!all_finite(s->p, NP) || !all_finite(s->u, NU)) return "holds a parameter or input that is not finite";
    if (!failed && (!all_finite(s->x, NX) || !all_finite(s->z, NZ)))
        return "holds a state that is not finite outside StepFailed and Error";
    if (s->state & (StepComplete | StepFailed | EventMode | ContinuousTimeMode | Terminated)) {
        if (SAMPLE_PERIOD_INDEX >= 0 && !(s->p[SAMPLE_PERIOD_INDEX >= 0 ? SAMPLE_PERIOD_INDEX : 0] > 0))
            return "holds a sample period that is not positive";
        if (SOLVER_STEP_INDEX >= 0 && !(s->p[SOLVER_STEP_INDEX >= 0 ? SOLVER_STEP_INDEX : 0] > 0))
            return "holds a solver_step that is not positive";
    }
    return NULL;
}

/* The state behind an FMUstate pointer, or NULL (logged) if it is not this FMU's. */
static StoredState *own_state(Instance *c, const char *function, void *FMUstate) {
    StoredState *st = (StoredState *)FMUstate;
    const char *why;
    if (!st) {
        log_message(c, StatusError, "%s: FMUstate is NULL", function);
        return NULL;
    }
    if ((why = tag_problem(&st->tag)) != NULL) {
        log_message(c, StatusError, "%s: the FMUstate %s", function, why);
        return NULL;
    }
    return st;
}


/* ---- life cycle --------------------------------------------------------------- */

Instance *instance_new(const char *name, InterfaceType type, int logging, LogFunction log, void *log_env,
                       const LayerNames *names) {
    Instance *c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->log = log;
    c->log_env = log_env;
    c->names = names;
    c->instance_name = (char *)malloc(strlen(name) + 1);
    if (!c->instance_name) { free(c); return NULL; }
    strcpy(c->instance_name, name);
    c->logging = logging ? 1 : 0;
    c->type = type;
    variable_codes(c);
    instance_reset(c);
    return c;
}

void instance_free(Instance *c) {
    if (!c) return;
    free(c->log_env);
    free(c->instance_name);
    free(c);
}

Status set_debug_logging(Instance *c, const char *function, int on, size_t n, const char *const categories[]) {
    size_t i;
    GATE(function, ~0);
    for (i = 0; i < n; i++) {
        if (!categories || !categories[i] ||
            (strcmp(categories[i], "logStatusError") && strcmp(categories[i], "logAll")))
            return FAIL(c, "%s: unknown log category %.64s (known: logStatusError, logAll)", function,
                        categories && categories[i] ? categories[i] : "(null)");
    }
    c->logging = on ? 1 : 0;
    return StatusOK;
}

Status setup_experiment(Instance *c, const char *function, double start, int stop_defined, double stop) {
    if (!isfinite(start)) return FAIL(c, "%s: start time is not finite", function);
    if (stop_defined && !(stop >= start && isfinite(stop)))
        return FAIL(c, "%s: stop time %g is not a finite time after the start time %g", function, stop, start);
    c->s.time = c->s.start_time = c->s.last_ok_time = start;
    c->s.stop_defined = stop_defined ? 1 : 0;
    c->s.stop_time = stop_defined ? stop : 0.0;
    return StatusOK;
}

Status enter_initialization(Instance *c) {
    c->s.state = InitializationMode;
    c->valid = 0;
    return StatusOK;
}

#if NCHECKS > 0
/* "text0 v1 text1 v2 ..." with each number printed by a literal %g. */
static void check_message(const CheckMessage *m, const double *values, char *out, size_t n) {
    int k;
    char num[32];
    out[0] = '\0';
    strncat(out, m->text[0], n - strlen(out) - 1);
    for (k = 0; k < m->n_values && k < CHECK_VALUES; k++) {
        snprintf(num, sizeof num, "%g", values[k]);
        strncat(out, num, n - strlen(out) - 1);
        strncat(out, m->text[k + 1], n - strlen(out) - 1);
    }
}
#endif

/* The checks are functions of the parameters alone: on the parameters they last passed on
 * (every run of a campaign that resets the instance and sets other blocks' values) they pass
 * again, so they run only when a parameter differs bit for bit. */
static Status run_checks(Instance *c, const char *function) {
#if NCHECKS > 0
    double out[CHECK_WIDTH * NCHECKS];
    int i;
    if (c->checks_passed && memcmp(c->checked_p, c->s.p, sizeof c->checked_p) == 0) return StatusOK;
    c->arg[0] = c->s.p;
    c->res[0] = out;
    if (mdl_checks(c->arg, c->res, c->iw, c->w, 0)) return model_failed(c, function, "mdl_checks");
    for (i = 0; i < NCHECKS; i++) {
        if (out[CHECK_WIDTH * i] > 0) {
            char msg[512];
            check_message(&CHECK_MESSAGES[i], &out[CHECK_WIDTH * i + 1], msg, sizeof msg);
            c->s.state = ErrorState;
            c->checks_passed = 0;
            return FAIL(c, "%s: %s", function, msg);
        }
    }
    memcpy(c->checked_p, c->s.p, sizeof c->checked_p);
    c->checks_passed = 1;
#else
    (void)c; (void)function;
#endif
    return StatusOK;
}

Status exit_initialization(Instance *c, const char *function) {
    int bad;
    const char *failed;
    if (SAMPLE_PERIOD_INDEX >= 0 && !(sample_period(c) > 0)) {
        c->s.state = ErrorState;
        return FAIL(c, "%s: sample period %s must be > 0, was %g", function,
                    VARIABLES[SAMPLE_PERIOD_INDEX >= 0 ? SAMPLE_PERIOD_INDEX : 0].name, sample_period(c));
    }
    if (SOLVER_STEP_INDEX >= 0 && !(solver_step(c) > 0)) {
        c->s.state = ErrorState;
        return FAIL(c, "%s: solver_step must be > 0, was %g", function, solver_step(c));
    }
    if (run_checks(c, function) != StatusOK) return StatusError;
    if ((failed = compute(c, 0)) != NULL) return model_failed(c, function, failed);
    if ((bad = first_nonfinite(c->s.x, NX)) >= 0) {
        c->s.state = ErrorState;
        return FAIL(c, "%s: initial value of state %s is not finite", function, STATE_NAMES[bad]);
    }
    c->s.n_samples = 0;
    c->s.last_ok_time = c->s.time;
    c->s.state = c->type == CoSimulation && !c->event_mode_used ? StepComplete : EventMode;
    c->valid = 0;
    return StatusOK;
}

Status terminate(Instance *c, const char *function) {
    GATE(function, EventMode | ContinuousTimeMode | StepComplete | StepFailed);
    c->s.state = Terminated;
    return StatusOK;
}

/* ---- values in the representation of the layer ------------------------------- */

/* Integer and Boolean values travel as doubles inside the model; these convert
 * in chunks so that no call needs a buffer sized by the caller's count. */
#define CHUNK 64

/* Integer and Boolean values, through a double buffer. */
static Status get_converted(Instance *c, const char *function, const unsigned int vr[], size_t n,
                            VariableType type, Representation rep, void *out) {
    double buf[CHUNK];
    size_t done = 0, k, i;
    Status st;
    if (n > 0 && !out) return get_doubles(c, function, vr, n, type, NULL);
    do {
        k = n - done > CHUNK ? CHUNK : n - done;
        st = get_doubles(c, function, vr ? vr + done : NULL, k, type, buf);
        if (st != StatusOK) return st;
        for (i = 0; i < k; i++) {
            size_t j = done + i;
            if (rep == AS_C_BOOL) {
                ((bool *)out)[j] = buf[i] != 0.0;
            } else if (rep == AS_INT_BOOLEAN) {
                ((int *)out)[j] = buf[i] != 0.0 ? 1 : 0;
            } else if (buf[i] >= (double)INT32_MIN && buf[i] <= (double)INT32_MAX) {
                ((int32_t *)out)[j] = (int32_t)llround(buf[i]);
            } else {
                return FAIL(c, "%s: value %g of %s does not fit an %s", function, buf[i], VARIABLES[vr[j]].name,
                            c->names->integer);
            }
        }
        done += k;
    } while (done < n);
    return StatusOK;
}

Status get_values(Instance *c, const char *function, const unsigned int vr[], size_t n, VariableType type,
                  Representation rep, void *out) {
    /* Reals go straight through: the converting path's buffer would cost every call. */
    return rep == AS_DOUBLE ? get_doubles(c, function, vr, n, type, (double *)out)
                            : get_converted(c, function, vr, n, type, rep, out);
}

static Status set_converted(Instance *c, const char *function, const unsigned int vr[], size_t n,
                            VariableType type, Representation rep, const void *in) {
    double buf[CHUNK];
    size_t done = 0, k, i;
    Status st;
    if (n > 0 && !in) return set_doubles(c, function, vr, n, type, NULL);
    do {
        k = n - done > CHUNK ? CHUNK : n - done;
        for (i = 0; i < k; i++) {
            size_t j = done + i;
            buf[i] = rep == AS_C_BOOL ? (((const bool *)in)[j] ? 1.0 : 0.0)
                   : rep == AS_INT_BOOLEAN ? (((const int *)in)[j] ? 1.0 : 0.0)
                   : (double)((const int32_t *)in)[j];
        }
        st = set_doubles(c, function, vr ? vr + done : NULL, k, type, buf);
        if (st != StatusOK) return st;
        done += k;
    } while (done < n);
    return StatusOK;
}

Status set_values(Instance *c, const char *function, const unsigned int vr[], size_t n, VariableType type,
                  Representation rep, const void *in) {
    return rep == AS_DOUBLE ? set_doubles(c, function, vr, n, type, (const double *)in)
                            : set_converted(c, function, vr, n, type, rep, in);
}

/* ---- co-simulation step ----------------------------------------------------------- */

int at_sample_instant(const Instance *c) { return sample_due(c); }

double next_sample_after_now(const Instance *c) {
    return next_sample_time(c) + (sample_due(c) ? sample_period(c) : 0.0);
}

Status do_step(Instance *c, const char *function, double current, double h, int stop_at_sample, double *ended_at) {
    double t, end, tk, next = 0.0, ts = 0.0;
    Status st;
    const char *failed;
    if (!(h > 0) || !isfinite(h))
        return FAIL(c, "%s: communication step size must be > 0, was %g", function, h);
    if (!isfinite(current) || fabs(current - c->s.time) > TIME_TOL(c->s.time))
        return FAIL(c, "%s: communication point %.17g does not continue the last one (%.17g)", function, current,
                    c->s.time);
    t = current;
    end = t + h;
    if (!(end > t))
        return FAIL(c, "%s: communication step size %g is below the time resolution at t = %.17g", function, h, t);
    if (c->s.stop_defined && end > c->s.stop_time + TIME_TOL(c->s.stop_time))
        return FAIL(c, "%s: the step to t = %.17g goes past the stop time %.17g given to %s", function, end,
                    c->s.stop_time, c->names->setup);
    if (step_refused(c, function, t, end)) return StatusError;
    if (memcmp(&t, &c->s.time, sizeof t) != 0) {   /* within TIME_TOL, but not the time computed at */
        c->s.time = t;
        c->valid &= VALID_W;
    }
    if (NZ > 0) {
        ts = sample_period(c);
        if (sample_due(c) && (failed = commit_sample(c, next_sample_time(c))) != NULL)
            return model_failed(c, function, failed);
        for (tk = next_sample_time(c); tk < end - 1e-6 * ts; tk = next) {
            if ((st = integrate(c, function, t, tk)) != StatusOK) return st;
            t = tk;
            c->s.time = t;
            if (stop_at_sample) {   /* the importer sets the inputs at tk and the update is taken then */
                c->s.last_ok_time = tk;
                c->valid &= VALID_W;
                *ended_at = tk;
                return StatusOK;
            }
            if ((failed = commit_sample(c, tk)) != NULL) return model_failed(c, function, failed);
            next = next_sample_time(c);
            if (!(next > tk)) {
                c->s.state = ErrorState;
                return FAIL(c, "%s: sample instants of Ts = %g s no longer advance at t = %.17g "
                               "(below the time resolution)", function, ts, tk);
            }
        }
    }
    if ((st = integrate(c, function, t, end)) != StatusOK) return st;
    c->s.time = end;
    c->s.last_ok_time = end;
    c->valid &= VALID_W;
    *ended_at = end;
    return StatusOK;
}

/* ---- FMU state ----------------------------------------------------------------------- */

Status state_get(Instance *c, const char *function, void **FMUstate) {
    StoredState *st;
    GATE(function, ~0);
    if (!FMUstate) return FAIL(c, "%s: FMUstate pointer is NULL", function);
    if (*FMUstate) {
        if (!(st = own_state(c, function, *FMUstate))) return StatusError;
    } else {
        st = (StoredState *)malloc(sizeof(StoredState));
        if (!st) return FAIL(c, "%s: out of memory", function);
        *FMUstate = st;
    }
    make_tag(&st->tag);
    memcpy(&st->s, &c->s, sizeof(Snapshot));
    return StatusOK;
}

Status state_set(Instance *c, const char *function, void *FMUstate) {
    StoredState *st;
    const char *why;
    GATE(function, ~0);
    if (!(st = own_state(c, function, FMUstate))) return StatusError;
    if ((why = snapshot_problem(c, &st->s)) != NULL) return FAIL(c, "%s: the FMUstate %s", function, why);
    memcpy(&c->s, &st->s, sizeof(Snapshot));
    c->valid = 0;
    return StatusOK;
}

Status state_free(Instance *c, const char *function, void **FMUstate) {
    StoredState *st;
    GATE(function, ~0);
    if (!FMUstate) return FAIL(c, "%s: FMUstate pointer is NULL", function);
    if (!*FMUstate) return StatusOK;
    if (!(st = own_state(c, function, *FMUstate))) return StatusError;
    st->tag.magic = 0;
    free(st);
    *FMUstate = NULL;
    return StatusOK;
}

Status state_size(Instance *c, const char *function, void *FMUstate, size_t *size) {
    GATE(function, ~0);
    if (!size) return FAIL(c, "%s: size pointer is NULL", function);
    if (!own_state(c, function, FMUstate)) return StatusError;
    *size = sizeof(StoredState);
    return StatusOK;
}

/* The serialized form is the tagged state, byte for byte. */
Status state_serialize(Instance *c, const char *function, void *FMUstate, unsigned char *out, size_t size) {
    StoredState *st;
    GATE(function, ~0);
    if (!out) return FAIL(c, "%s: serializedState is NULL", function);
    if (!(st = own_state(c, function, FMUstate))) return StatusError;
    if (size < sizeof(StoredState))
        return FAIL(c, "%s: buffer of %u bytes is too small, need %u", function, (unsigned)size,
                    (unsigned)sizeof(StoredState));
    memcpy(out, st, sizeof(StoredState));
    return StatusOK;
}

Status state_deserialize(Instance *c, const char *function, const unsigned char *in, size_t size, void **FMUstate) {
    StoredState *st, copy;
    const char *why;
    GATE(function, ~0);
    if (!in || !FMUstate) return FAIL(c, "%s: NULL argument", function);
    if (size != sizeof(StoredState))
        return FAIL(c, "%s: %u bytes is not a serialized state of this FMU (expected %u)", function,
                    (unsigned)size, (unsigned)sizeof(StoredState));
    memcpy(&copy, in, sizeof copy);   /* the bytes need not be aligned */
    if ((why = tag_problem(&copy.tag)) != NULL) return FAIL(c, "%s: the serialized state %s", function, why);
    if ((why = snapshot_problem(c, &copy.s)) != NULL) return FAIL(c, "%s: the serialized state %s", function, why);
    if (*FMUstate) {
        if (!(st = own_state(c, function, *FMUstate))) return StatusError;
    } else {
        st = (StoredState *)malloc(sizeof(StoredState));
        if (!st) return FAIL(c, "%s: out of memory", function);
        *FMUstate = st;
    }
    memcpy(st, &copy, sizeof copy);
    return StatusOK;
}

/* ---- directional and adjoint derivatives --------------------------------------------- */

#define DERIVATIVE_MODES (InitializationMode | EventMode | ContinuousTimeMode | StepComplete)

#if HAS_JVP
#define NB (NX_A > NU_A ? (NX_A > NY_A ? NX_A : NY_A) : (NU_A > NY_A ? NU_A : NY_A))

/* The slot of variable vr on one side of J = d(derivatives, outputs)/d(states, inputs), or -1
 * (logged): a known (*which 0: a state, 1: an input) or an unknown (0: a derivative, 1: an output). */
static int slot(Instance *c, const char *function, unsigned int vr, int unknown, int *which) {
    const VariableInfo *v = lookup(c, function, vr, TYPE_REAL);
    if (!v) return -1;
    if (!unknown && (v->state >= 0 || v->kind == KIND_INPUT)) {
        *which = v->state < 0;
        return v->state >= 0 ? v->state : v->index;
    }
    if (unknown && (v->kind == KIND_OUTPUT || v->kind == KIND_DERIVATIVE)) {
        *which = v->kind == KIND_OUTPUT;
        return v->index;
    }
    log_message(c, StatusError, unknown ? "%s: unknown %s is neither an output nor a derivative"
                                        : "%s: known %s is neither a state nor an input", function, v->name);
    return -1;
}

/* J seed (forward, mdl_jvp: seeds on the knowns) or J^T seed (reverse, mdl_vjp: seeds on the
 * unknowns); the generated function takes (t, x, z, u, p, w, in0, in1) -> (out0, out1) with the
 * slots of slot() in that order. */
static Status derivative(Instance *c, const char *function, int reverse, const unsigned int unknowns[],
                         size_t n_unknown, const unsigned int knowns[], size_t n_known, const double seed[],
                         double sensitivity[]) {
    double in[2][NB], out[2][NB], tm = c->s.time;
    const double *args[8];
    double *res[2];
    const unsigned int *seeded = reverse ? unknowns : knowns, *sensed = reverse ? knowns : unknowns;
    size_t i, n_seeded = reverse ? n_unknown : n_known, n_sensed = reverse ? n_known : n_unknown;
    int k, which;
    GATE(function, DERIVATIVE_MODES);
    if ((n_known && !knowns) || (n_unknown && !unknowns) || (n_seeded && !seed) || (n_sensed && !sensitivity))
        return FAIL(c, "%s: NULL array", function);
    memset(in, 0, sizeof in);
    for (i = 0; i < n_seeded; i++) {
        if ((k = slot(c, function, seeded[i], reverse, &which)) < 0) return StatusError;
        in[which][k] += seed[i];
    }
    for (i = 0; i < n_sensed; i++)   /* every variable checked before anything is computed */
        if (slot(c, function, sensed[i], !reverse, &which) < 0) return StatusError;
    COMPUTE(c, function, 0);
    args[0] = &tm; args[1] = c->s.x; args[2] = c->s.z; args[3] = c->s.u; args[4] = c->s.p; args[5] = c->derived;
    args[6] = in[0]; args[7] = in[1];
    res[0] = out[0]; res[1] = out[1];
    if (eval(c, reverse ? mdl_vjp : mdl_jvp, 8, args, 2, res))
        return model_failed(c, function, reverse ? "mdl_vjp" : "mdl_jvp");
    for (i = 0; i < n_sensed; i++) {
        k = slot(c, function, sensed[i], !reverse, &which);
        sensitivity[i] = out[which][k];
    }
    return StatusOK;
}
#else
static Status derivative(Instance *c, const char *function, int reverse, const unsigned int unknowns[],
                         size_t n_unknown, const unsigned int knowns[], size_t n_known, const double seed[],
                         double sensitivity[]) {
    (void)reverse; (void)unknowns; (void)n_unknown; (void)knowns; (void)n_known; (void)seed; (void)sensitivity;
    GATE(function, ~0);
    return FAIL(c, "%s: not provided by this sampled block", function);
}
#endif

Status directional_derivative(Instance *c, const char *function, const unsigned int unknowns[], size_t n_unknown,
                              const unsigned int knowns[], size_t n_known, const double seed[], double sensitivity[]) {
    return derivative(c, function, 0, unknowns, n_unknown, knowns, n_known, seed, sensitivity);
}

Status adjoint_derivative(Instance *c, const char *function, const unsigned int unknowns[], size_t n_unknown,
                          const unsigned int knowns[], size_t n_known, const double seed[], double sensitivity[]) {
    return derivative(c, function, 1, unknowns, n_unknown, knowns, n_known, seed, sensitivity);
}

/* ---- model exchange ------------------------------------------------------------------- */

#define ME_READABLE (InitializationMode | EventMode | ContinuousTimeMode | Terminated | ErrorState)

Status set_time(Instance *c, const char *function, double time) {
    GATE(function, EventMode | ContinuousTimeMode);
    if (c->type != ModelExchange) return FAIL(c, "%s: instance is not model exchange", function);
    if (!isfinite(time)) return FAIL(c, "%s: time is not finite", function);
    c->s.time = time;
    c->valid &= VALID_W;
    return StatusOK;
}

Status set_continuous_states(Instance *c, const char *function, const double x[], size_t nx) {
    size_t i;
    GATE(function, EventMode | ContinuousTimeMode);
    if (c->type != ModelExchange) return FAIL(c, "%s: instance is not model exchange", function);
    if (nx != (size_t)NX) return FAIL(c, "%s: expected %d states but got %u", function, NX, (unsigned)nx);
    if (nx && !x) return FAIL(c, "%s: NULL array", function);
    for (i = 0; i < nx; i++)
        if (!isfinite(x[i])) return FAIL(c, "%s: state %u is not finite", function, (unsigned)i + 1);
    for (i = 0; i < nx; i++) c->s.x[i] = x[i];
    c->valid &= VALID_W;
    return StatusOK;
}

Status get_derivatives(Instance *c, const char *function, double out[], size_t nx) {
    size_t i;
    GATE(function, ME_READABLE);
    if (nx != (size_t)NX) return FAIL(c, "%s: expected %d derivatives but got %u", function, NX, (unsigned)nx);
    if (nx && !out) return FAIL(c, "%s: NULL array", function);
    COMPUTE(c, function, VALID_XDOT);
    for (i = 0; i < nx; i++) out[i] = c->xdot[i];
    return StatusOK;
}

Status get_continuous_states(Instance *c, const char *function, double out[], size_t nx) {
    size_t i;
    GATE(function, ME_READABLE);
    if (nx != (size_t)NX) return FAIL(c, "%s: expected %d states but got %u", function, NX, (unsigned)nx);
    if (nx && !out) return FAIL(c, "%s: NULL array", function);
    COMPUTE(c, function, 0);
    for (i = 0; i < nx; i++) out[i] = c->s.x[i];
    return StatusOK;
}

Status get_nominals(Instance *c, const char *function, double out[], size_t nx) {
    size_t i;
    GATE(function, ~0);
    if (nx != (size_t)NX) return FAIL(c, "%s: expected %d states but got %u", function, NX, (unsigned)nx);
    if (nx && !out) return FAIL(c, "%s: NULL array", function);
    for (i = 0; i < nx; i++) out[i] = 1.0;
    return StatusOK;
}

Status enter_mode(Instance *c, const char *function, int from, int interface, int to) {
    GATE(function, from);
    if ((int)c->type != interface)
        return FAIL(c, "%s: instance is not %s", function, interface == ModelExchange ? "model exchange" : "co-simulation");
    c->s.state = to;
    return StatusOK;
}

Status completed_integrator_step(Instance *c, const char *function, int outputs_given) {
    GATE(function, ContinuousTimeMode);
    if (!outputs_given) return FAIL(c, "%s: NULL argument", function);
    return StatusOK;
}

Status no_event_indicators(Instance *c, const char *function, size_t ni) {
    GATE(function, ME_READABLE);
    if (ni != 0) return FAIL(c, "%s: this FMU has no event indicators, asked for %u", function, (unsigned)ni);
    return StatusOK;
}

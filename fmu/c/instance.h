/* The block-facing core shared by the FMI 2 and FMI 3 layers
 * (fmi2Functions.c, fmi3Functions.c), in the manner of the Modelica
 * Reference-FMUs' model.c under their fmi2Functions.c / fmi3Functions.c.
 *
 * instance.c knows the block (config.h, the generated model functions) and
 * nothing of an FMI version: instance data, evaluation of the generated
 * functions, RK4 / sampling / stop-time logic, value access by index, the
 * tagged FMU state snapshot, initialization checks and logging. A layer maps
 * its API onto these functions, passing its own function names so that every
 * message names the entry point that was called.
 *
 * Status values are those FMI 2 and FMI 3 share (OK 0, Warning 1, Discard 2,
 * Error 3), so a layer casts them to its own status type.
 */
#ifndef ARMCOSIM_INSTANCE_H
#define ARMCOSIM_INSTANCE_H

#include <stddef.h>

#include "model.h"
#include "config.h"

#define NX_A ALLOC_SIZE(NX)
#define NZ_A ALLOC_SIZE(NZ)
#define NU_A ALLOC_SIZE(NU)
#define NY_A ALLOC_SIZE(NY)
#define NP_A ALLOC_SIZE(NP)
#define NW_A ALLOC_SIZE(NW)
#define NY1 (NY - NY0)

#if defined(__GNUC__)
#define PRINTF_LIKE(f, a) __attribute__((format(printf, f, a)))
#else
#define PRINTF_LIKE(f, a)
#endif

typedef enum { StatusOK = 0, StatusWarning = 1, StatusDiscard = 2, StatusError = 3 } Status;
typedef enum { ModelExchange, CoSimulation } InterfaceType;

/* How a layer hands a formatted, '%'-escaped message to its environment. */
typedef void (*LogFunction)(void *env, const char *instance_name, Status status, const char *message);

/* The names of a layer's entry points that shared messages refer to. */
typedef struct {
    const char *setup;        /* where the stop time is given */
    const char *exit_init;    /* fmiXExitInitializationMode */
    const char *do_step;      /* fmiXDoStep */
    const char *integer;      /* the C integer type values are converted to */
    const char *type_names[3];  /* of TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN in this version */
} LayerNames;

/* Everything that makes up the FMU state; copied whole by Get/SetFMUstate. */
typedef struct {
    double time;
    double start_time;
    double stop_time;      /* meaningful when stop_defined */
    double last_ok_time;   /* last successful time */
    double n_samples;      /* committed samples, an integer stored exactly */
    int state;
    int stop_defined;
    double x[NX_A];
    double z[NZ_A];
    double u[NU_A];
    double p[NP_A];
} Snapshot;

typedef struct {
    Snapshot s;
    double y[NY_A];             /* outputs, stored as config.h's indices say: NY0 without feedthrough first */
    double xdot[NX_A];
    double z_eval[NZ_A];        /* the update at the current sample instant (committed by a step) */
    double derived[NW_A];       /* mdl_derived(p): the parameter-only work, once per parameter change */
    double checked_p[NP_A];     /* parameters on which every check last passed (checks_passed) */
    int checks_passed;
    int valid;                  /* VALID_* bits: what is up to date with time, states, inputs, parameters */
    int logging;
    InterfaceType type;
    int event_mode_used;        /* FMI 3 co-simulation: the importer handles sample instants in event mode */
    int early_return_allowed;   /* FMI 3 co-simulation: a step may end early, at a sample instant */
    char *instance_name;
    LogFunction log;
    void *log_env;              /* owned by the layer; freed with the instance */
    const LayerNames *names;
    /* CasADi work memory */
    const casadi_real *arg[SZ_ARG];
    casadi_real *res[SZ_RES];
    casadi_int iw[ALLOC_SIZE(SZ_IW)];
    casadi_real w[ALLOC_SIZE(SZ_W)];
    /* RK4 scratch */
    double k1[NX_A], xs[NX_A];
    /* per value reference, filled by instance_new (see variable_codes) */
    const double *get_slot[NVR];
    double *set_slot[NVR];
    unsigned char code[NVR];
} Instance;

#define AFTER_INIT (EventMode | ContinuousTimeMode | StepComplete | StepFailed | Terminated | ErrorState)
#define SETTABLE (Instantiated | InitializationMode | EventMode | ContinuousTimeMode | StepComplete)

void log_message(Instance *c, Status status, const char *fmt, ...) PRINTF_LIKE(3, 4);
int not_allowed(Instance *c, const char *function, int mask);

#define FAIL(c, ...) (log_message((c), StatusError, __VA_ARGS__), (int)StatusError)

/* The state test inline (it runs on every call); the message only when it fails. */
#define GATE(function, mask) \
    do { if (!c) return (int)StatusError; \
         if (!(c->s.state & (mask)) && not_allowed(c, function, (mask))) return (int)StatusError; } while (0)

/* A new instance in Instantiated, or NULL when out of memory; it owns log_env (freed with it). */
Instance *instance_new(const char *name, InterfaceType type, int logging, LogFunction log, void *log_env,
                       const LayerNames *names);
void instance_free(Instance *c);
void instance_reset(Instance *c);

Status set_debug_logging(Instance *c, const char *function, int on, size_t n, const char *const categories[]);
Status setup_experiment(Instance *c, const char *function, double start, int stop_defined, double stop);
Status enter_initialization(Instance *c);
Status exit_initialization(Instance *c, const char *function);
Status terminate(Instance *c, const char *function);

/* Values by value reference; Integer and Boolean travel as doubles inside the model. */
typedef enum { AS_DOUBLE, AS_INT32, AS_INT_BOOLEAN, AS_C_BOOL } Representation;
Status get_values(Instance *c, const char *function, const unsigned int vr[], size_t n, VariableType type,
                  Representation rep, void *out);
Status set_values(Instance *c, const char *function, const unsigned int vr[], size_t n, VariableType type,
                  Representation rep, const void *in);

/* Co-simulation: one communication step. With stop_at_sample (FMI 3 event mode) the step ends
 * early at the first sample instant after its start; *ended_at says where it ended. */
Status do_step(Instance *c, const char *function, double current, double h, int stop_at_sample, double *ended_at);
/* Sampled blocks: is the current time a sample instant? the next one after the current time. */
int at_sample_instant(const Instance *c);
double next_sample_after_now(const Instance *c);

/* FMU state: get, set, free, serialize (an opaque StoredState behind void *). */
Status state_get(Instance *c, const char *function, void **FMUstate);
Status state_set(Instance *c, const char *function, void *FMUstate);
Status state_free(Instance *c, const char *function, void **FMUstate);
Status state_size(Instance *c, const char *function, void *FMUstate, size_t *size);
Status state_serialize(Instance *c, const char *function, void *FMUstate, unsigned char *out, size_t size);
Status state_deserialize(Instance *c, const char *function, const unsigned char *in, size_t size, void **FMUstate);

/* Derivatives: seeds/sensitivities by value reference. The directional one needs states or inputs as
 * knowns and outputs or derivatives as unknowns; the adjoint takes them the other way round. */
Status directional_derivative(Instance *c, const char *function, const unsigned int unknowns[], size_t n_unknown,
                              const unsigned int knowns[], size_t n_known, const double seed[], double sensitivity[]);
Status adjoint_derivative(Instance *c, const char *function, const unsigned int unknowns[], size_t n_unknown,
                          const unsigned int knowns[], size_t n_known, const double seed[], double sensitivity[]);

/* Model exchange. */
Status set_time(Instance *c, const char *function, double time);
Status set_continuous_states(Instance *c, const char *function, const double x[], size_t nx);
Status get_derivatives(Instance *c, const char *function, double out[], size_t nx);
Status get_continuous_states(Instance *c, const char *function, double out[], size_t nx);
Status get_nominals(Instance *c, const char *function, double out[], size_t nx);
Status no_event_indicators(Instance *c, const char *function, size_t ni);
/* Leave one of the states in `from` for `to`, on an instance of `interface` (InterfaceType) only. */
Status enter_mode(Instance *c, const char *function, int from, int interface, int to);
/* The checks of fmiXCompletedIntegratorStep (the layer writes its false flags on StatusOK). */
Status completed_integrator_step(Instance *c, const char *function, int outputs_given);

#endif

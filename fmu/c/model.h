/* The contract between one generated block (config.h + model_functions.c)
 * and the block-facing core (instance.c) under the FMI 2 and FMI 3 layers
 * (fmi2Functions.c, fmi3Functions.c), in the manner of the Modelica
 * Reference-FMUs' include/model.h.
 *
 * config.h, generated per block, must define:
 *   MODEL_IDENTIFIER_STRING, INSTANTIATION_TOKEN
 *   NX (continuous states), NZ (discrete states), NU (inputs), NY (outputs),
 *   NY0 (outputs that depend on no input, stored first in y), NW (derived values),
 *   NP (parameters), NVR (value references), NCHECKS
 *   HAS_MODEL_EXCHANGE, HAS_JVP (0/1)
 *   SAMPLE_PERIOD_INDEX, SOLVER_STEP_INDEX (index into p, or -1)
 *   SZ_ARG, SZ_RES, SZ_IW, SZ_W (largest CasADi work sizes)
 *   VARIABLES[NVR] (VariableInfo), P_START[NP], U_START[NU],
 *   CHECK_MESSAGES[NCHECKS] (CheckMessage), STATE_NAMES[NX] (names of the continuous states);
 *   the tables only where ARMCOSIM_DEFINE_TABLES is defined (instance.c)
 * and include the CasADi header declaring (fmu/codegen.py's model_code says
 * what each computes; w is always mdl_derived(p)):
 *   mdl_derived (p) -> w                                     parameter-only work
 *   mdl_out0 (t, x, z, u, p, w) -> y[0 .. NY0-1]             if NY0 > 0
 *   mdl_out1 (t, x, z, u, p, w) -> (y[NY0 .. NY-1], xdot)    if NY > NY0 or NX > 0
 *   mdl_derivatives (t, x, z, u, p, w) -> xdot               if NX > 0
 *   mdl_step (t, h, x, z, u, p, w, k1) -> x_next             if NX > 0: one RK4 step, k1 = xdot(t, x)
 *   mdl_sample (t, tk, x, z, u, p, w) -> (z_next, y)         if NZ > 0: update at tk, outputs at t
 *   mdl_initial (t, x, z, u, p, w) -> (x0, z0)
 *   mdl_jvp (t, x, z, u, p, w, dx, du) -> (dxdot, dy)        if HAS_JVP
 *   mdl_vjp (t, x, z, u, p, w, bxdot, by) -> (bx, bu)        if HAS_JVP: the transpose of mdl_jvp
 *   mdl_checks (p) -> CHECK_WIDTH values per check           if NCHECKS
 */
#ifndef ARMCOSIM_MODEL_H
#define ARMCOSIM_MODEL_H

typedef enum { KIND_PARAMETER, KIND_INPUT, KIND_OUTPUT, KIND_STATE, KIND_DERIVATIVE } VariableKind;
typedef enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN } VariableType;

typedef struct {
    const char *name;
    VariableKind kind;
    VariableType type;
    int index;        /* into p, u, y, x or xdot according to kind */
    int state;        /* continuous state this variable holds, or -1 */
    int tunable;      /* parameters: may change after initialization */
} VariableInfo;

/* A check's values: [violated, v1 .. v4]; its message is data, never a printf
 * format: n_values numbers go between the n_values + 1 text pieces. */
#define CHECK_VALUES 4
#define CHECK_WIDTH (1 + CHECK_VALUES)
typedef struct {
    int n_values;
    const char *text[CHECK_VALUES + 1];
} CheckMessage;

/* Instance states, one bit each so that every entry point checks a mask. */
typedef enum {
    StartAndEnd        = 1 << 0,
    Instantiated       = 1 << 1,
    InitializationMode = 1 << 2,
    EventMode          = 1 << 3,
    ContinuousTimeMode = 1 << 4,
    StepComplete       = 1 << 5,
    StepFailed         = 1 << 6,
    Terminated         = 1 << 7,
    ErrorState         = 1 << 8
} ModelState;

#define ALLOC_SIZE(n) ((n) > 0 ? (n) : 1)

#endif

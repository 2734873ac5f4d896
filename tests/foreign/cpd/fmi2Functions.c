/* The FMI 2.0 co-simulation API of cpd, a thin layer over model.c.
 * Every function first checks the instance's state against the states it is
 * allowed in and refuses with fmi2Error and a logged reason otherwise. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

typedef struct {
    char *name;
    fmi2CallbackFunctions cb;
    ModelState state;
    double time;
    ModelData data;
} Instance;

static const char *stateName(ModelState s) {
    switch (s) {
    case Instantiated: return "Instantiated";
    case InitializationMode: return "InitializationMode";
    case StepComplete: return "StepComplete";
    case Terminated: return "Terminated";
    case Error: return "Error";
    default: return "?";
    }
}

static void logError(Instance *c, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, fmi2Error, "logStatusError", "%s", buf);
}

#define ALLOWED(f, mask)                                                                          \
    do {                                                                                          \
        if (!c) return fmi2Error;                                                                 \
        if (!(c->state & (mask))) {                                                               \
            logError(c, "%s: not allowed in state %s", f, stateName(c->state));                  \
            return fmi2Error;                                                                     \
        }                                                                                         \
    } while (0)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String token, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)resources; (void)visible; (void)loggingOn;
    if (!cb || !name) return NULL;
    if (type != fmi2CoSimulation || !token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        if (cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                                   "fmi2Instantiate: co-simulation only, and the GUID must be %s", INSTANTIATION_TOKEN);
        return NULL;
    }
    Instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->name = strdup(name);
    c->cb = *cb;
    c->state = Instantiated;
    setStartValues(&c->data);
    return c;
}

void fmi2FreeInstance(fmi2Component comp) {
    Instance *c = comp;
    if (!c) return;
    free(c->name);
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    Instance *c = comp;
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    ALLOWED("fmi2SetupExperiment", Instantiated);
    c->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    Instance *c = comp;
    ALLOWED("fmi2EnterInitializationMode", Instantiated);
    c->state = InitializationMode;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    Instance *c = comp;
    ALLOWED("fmi2ExitInitializationMode", InitializationMode);
    c->state = StepComplete;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    Instance *c = comp;
    ALLOWED("fmi2Terminate", StepComplete);
    c->state = Terminated;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    Instance *c = comp;
    ALLOWED("fmi2Reset", Instantiated | InitializationMode | StepComplete | Terminated | Error);
    c->state = Instantiated;
    c->time = 0.0;
    setStartValues(&c->data);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Instance *c = comp;
    ALLOWED("fmi2GetReal", InitializationMode | StepComplete | Terminated | Error);
    calculateValues(&c->data);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_VARIABLES) {
            logError(c, "fmi2GetReal: unknown value reference %u", vr[i]);
            return fmi2Error;
        }
        value[i] = c->data.v[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    Instance *c = comp;
    ALLOWED("fmi2SetReal", Instantiated | InitializationMode | StepComplete);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= FIRST_OUTPUT) {
            logError(c, "fmi2SetReal: %s (value reference %u) is not an input or parameter",
                     vr[i] < N_VARIABLES ? variableName(vr[i]) : "?", vr[i]);
            return fmi2Error;
        }
        if (!isfinite(value[i])) {
            logError(c, "fmi2SetReal: refusing non-finite value for %s", variableName(vr[i]));
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < n; i++) c->data.v[vr[i]] = value[i];
    return fmi2OK;
}

#define NO_SUCH_TYPE(F, T)                                                                         \
    fmi2Status F(fmi2Component comp, const fmi2ValueReference vr[], size_t n, T value[]) {       \
        Instance *c = comp;                                                                       \
        (void)value;                                                                              \
        ALLOWED(#F, Instantiated | InitializationMode | StepComplete | Terminated | Error);      \
        if (n > 0) {                                                                              \
            logError(c, #F ": unknown value reference %u (cpd has Real variables only)", vr[0]); \
            return fmi2Error;                                                                     \
        }                                                                                         \
        return fmi2OK;                                                                            \
    }
NO_SUCH_TYPE(fmi2GetInteger, fmi2Integer)
NO_SUCH_TYPE(fmi2GetBoolean, fmi2Boolean)
NO_SUCH_TYPE(fmi2GetString, fmi2String)
NO_SUCH_TYPE(fmi2SetInteger, const fmi2Integer)
NO_SUCH_TYPE(fmi2SetBoolean, const fmi2Boolean)
NO_SUCH_TYPE(fmi2SetString, const fmi2String)

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Instance *c = comp;
    (void)noSetPrior;
    ALLOWED("fmi2DoStep", StepComplete);
    if (!(h > 0.0)) {
        logError(c, "fmi2DoStep: communication step size must be > 0 but was %g", h);
        return fmi2Error;
    }
    if (fabs(t - c->time) > 1e-9 * (1.0 + fabs(t))) {
        logError(c, "fmi2DoStep: communication point %.17g does not continue the last one (%.17g)", t, c->time);
        return fmi2Error;
    }
#ifdef CPD_HANG_IN_DOSTEP
    for (volatile int spin = 1; spin;) {
    }
#endif
#ifdef CPD_CRASH_IN_DOSTEP
    volatile double *nowhere = NULL;
    c->data.v[vr_tau1] = *nowhere;
#endif
    c->time = t + h;   /* no state: the output is algebraic in the inputs */
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    Instance *c = comp;
    ALLOWED("fmi2CancelStep", 0);
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    Instance *c = comp;
    ALLOWED("fmi2GetFMUstate", Instantiated | InitializationMode | StepComplete | Terminated);
    Instance *copy = *state ? *state : calloc(1, sizeof *copy);
    if (!copy) return fmi2Error;
    copy->state = c->state;
    copy->time = c->time;
    copy->data = c->data;
    *state = copy;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate state) {
    Instance *c = comp;
    ALLOWED("fmi2SetFMUstate", Instantiated | InitializationMode | StepComplete | Terminated);
    const Instance *s = state;
    if (!s) return fmi2Error;
    c->state = s->state;
    c->time = s->time;
    c->data = s->data;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    Instance *c = comp;
    ALLOWED("fmi2FreeFMUstate", Instantiated | InitializationMode | StepComplete | Terminated | Error);
    if (state && *state) {
        free(*state);
        *state = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate s, size_t *size) {
    Instance *c = comp;
    (void)s; (void)size;
    ALLOWED("fmi2SerializedFMUstateSize", 0);
    return fmi2Error;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate s, fmi2Byte data[], size_t size) {
    Instance *c = comp;
    (void)s; (void)data; (void)size;
    ALLOWED("fmi2SerializeFMUstate", 0);
    return fmi2Error;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte data[], size_t size, fmi2FMUstate *s) {
    Instance *c = comp;
    (void)data; (void)size; (void)s;
    ALLOWED("fmi2DeSerializeFMUstate", 0);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                        fmi2Real dz[]) {
    Instance *c = comp;
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    ALLOWED("fmi2GetDirectionalDerivative", 0);
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    Instance *c = comp;
    (void)vr; (void)n; (void)order; (void)value;
    ALLOWED("fmi2SetRealInputDerivatives", 0);
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    Instance *c = comp;
    (void)vr; (void)n; (void)order; (void)value;
    ALLOWED("fmi2GetRealOutputDerivatives", 0);
    return fmi2Error;
}

#define NO_STATUS(F, T)                                                                  \
    fmi2Status F(fmi2Component comp, const fmi2StatusKind k, T *v) {                    \
        Instance *c = comp;                                                             \
        (void)k; (void)v;                                                               \
        ALLOWED(#F, 0);                                                                 \
        return fmi2Error;                                                               \
    }
NO_STATUS(fmi2GetStatus, fmi2Status)
NO_STATUS(fmi2GetRealStatus, fmi2Real)
NO_STATUS(fmi2GetIntegerStatus, fmi2Integer)
NO_STATUS(fmi2GetBooleanStatus, fmi2Boolean)
NO_STATUS(fmi2GetStringStatus, fmi2String)

/* cpd: a PD joint controller written by hand in the style of the Modelica
 * Reference-FMUs (config.h: identifier, token, value references, model data;
 * model.c: start values, calculations, get/set; fmi2Functions.c: the API
 * layer, every function checking the instance's state first).
 *
 * Broken variants for the contract tests are compiled from the same sources:
 *   -DCPD_CRASH_IN_DOSTEP   dereference NULL in fmi2DoStep (a crash, SIGSEGV)
 *   -DCPD_RETURNS_NAN       tau[1] is NaN
 *   -DCPD_HANG_IN_DOSTEP    never return from fmi2DoStep                    */
#ifndef CPD_CONFIG_H
#define CPD_CONFIG_H

#define MODEL_IDENTIFIER cpd
#define INSTANTIATION_TOKEN "{8f3c2a6e-5b1d-4c7e-9a0f-cpd000000001}"

typedef enum {
    vr_Kp1, vr_Kp2, vr_Kv1, vr_Kv2,
    vr_qd1, vr_qd2, vr_dqd1, vr_dqd2, vr_ddqd1, vr_ddqd2,
    vr_q1, vr_q2, vr_dq1, vr_dq2,
    vr_tau1, vr_tau2,
    N_VARIABLES
} ValueReference;

/* first input and first output value reference (causality by range) */
#define FIRST_INPUT vr_qd1
#define FIRST_OUTPUT vr_tau1

typedef struct {
    double v[N_VARIABLES];
} ModelData;

#endif

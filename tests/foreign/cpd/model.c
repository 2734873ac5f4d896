/* cpd model: tau = Kp (qd - q) + Kv (dqd - dq), joint by joint (see config.h). */
#include <math.h>
#include "config.h"
#include "model.h"

void setStartValues(ModelData *m) {
    for (int i = 0; i < N_VARIABLES; i++) m->v[i] = 0.0;
    m->v[vr_Kp1] = m->v[vr_Kp2] = 200.0;
    m->v[vr_Kv1] = m->v[vr_Kv2] = 10.0;
}

void calculateValues(ModelData *m) {
    double *v = m->v;
    v[vr_tau1] = v[vr_Kp1] * (v[vr_qd1] - v[vr_q1]) + v[vr_Kv1] * (v[vr_dqd1] - v[vr_dq1]);
    v[vr_tau2] = v[vr_Kp2] * (v[vr_qd2] - v[vr_q2]) + v[vr_Kv2] * (v[vr_dqd2] - v[vr_dq2]);
#ifdef CPD_RETURNS_NAN
    v[vr_tau1] = NAN;
#endif
}

const char *variableName(unsigned vr) {
    static const char *names[N_VARIABLES] = {
        "Kp[1]", "Kp[2]", "Kv[1]", "Kv[2]", "qd[1]", "qd[2]", "dqd[1]", "dqd[2]", "ddqd[1]", "ddqd[2]",
        "q[1]", "q[2]", "dq[1]", "dq[2]", "tau[1]", "tau[2]"};
    return vr < N_VARIABLES ? names[vr] : "?";
}

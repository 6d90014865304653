/*
 * r' = v, v' = a, a' = (u - a) / tau: the acceleration follows the command u with time constant tau.
 * With u held over a step of h seconds the solution is closed-form (e = exp(-h / tau)):
 *   a(t+h) = u + (a - u) e
 *   v(t+h) = v + u h + (a - u) tau (1 - e)
 *   r(t+h) = r + v h + u h^2 / 2 + (a - u) tau (h - tau (1 - e))
 */
#include <math.h>

#include "model_api.h"

const VariableKind model_kinds[N_REALS] = {
    KIND_INPUT, KIND_INPUT, KIND_INPUT,
    KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
    KIND_PARAMETER,
};

void model_set_start_values(ModelData *m) {
    m->r[VR_TAU] = 0.05;
    m->r[VR_START_X] = -1.0;
    m->r[VR_START_Y] = 2.0;
    m->r[VR_START_Z] = 0.5;
}

const char *model_initialize(ModelData *m) {
    if (!(m->r[VR_TAU] > 0.0)) return "tau must be positive";
    for (int i = 0; i < 6; i++) m->x[i] = m->r[VR_START_X + i];
    for (int i = 6; i < 9; i++) m->x[i] = 0.0;
    return 0;
}

void model_do_step(ModelData *m, double h) {
    const double tau = m->r[VR_TAU];
    const double e = exp(-h / tau);
    double *x = m->x;
    for (int i = 0; i < 3; i++) {
        const double u = m->r[VR_ACC_X + i];
        const double d = x[6 + i] - u;
        x[i] += x[3 + i] * h + 0.5 * u * h * h + d * tau * (h - tau * (1.0 - e));
        x[3 + i] += u * h + d * tau * (1.0 - e);
        x[6 + i] = u + d * e;
    }
    model_outputs(m);
}

void model_outputs(ModelData *m) {
    for (int i = 0; i < 6; i++) m->r[VR_POS_X + i] = m->x[i];
}

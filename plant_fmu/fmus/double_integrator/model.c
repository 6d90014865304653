/*
 * Double integrator, integrated in closed form: with the input held over a step of h seconds,
 * r(t+h) = r + v h + a h^2 / 2 and v(t+h) = v + a h exactly. For Model Exchange, x' = (v, a).
 */
#include "model_api.h"

const VariableKind model_kinds[N_REALS] = {
    KIND_INPUT, KIND_INPUT, KIND_INPUT,
    KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
};

void model_set_start_values(ModelData *m) {
    (void)m; /* every variable starts at 0 (calloc / memset) */
}

const char *model_initialize(ModelData *m) {
    for (int i = 0; i < N_STATES; i++) m->x[i] = m->r[VR_X0 + i];
    return 0;
}

void model_do_step(ModelData *m, double h) {
    double *x = m->x;
    for (int i = 0; i < 3; i++) {
        const double a = m->r[VR_AX_CMD + i];
        x[i] += x[3 + i] * h + 0.5 * a * h * h;
        x[3 + i] += a * h;
    }
    model_outputs(m);
}

void model_outputs(ModelData *m) {
    for (int i = 0; i < N_STATES; i++) m->r[VR_X + i] = m->x[i];
}

void model_derivatives(const ModelData *m, double dx[N_STATES]) {
    for (int i = 0; i < 3; i++) {
        dx[i] = m->x[3 + i];
        dx[3 + i] = m->r[VR_AX_CMD + i];
    }
}

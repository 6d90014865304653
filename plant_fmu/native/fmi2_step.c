/* One FMI 2.0 co-simulation step in one call from Python: fmi2SetReal of the inputs, fmi2DoStep, fmi2GetReal
 * of the outputs, through the FMU's own functions (their addresses, from the library fmpy loaded).
 *
 * Each ctypes call converts its arguments and releases and takes back the GIL; the three calls of a step cost
 * more than a small model's step itself. Here the arguments are bound once in a step_args (plant_fmu/plant.py
 * fills it when the FMU is loaded) and a step is one call of three arguments. The statuses are the FMU's: the
 * step stops at the first call that returns more than fmi2Warning, and `call` says which one it was.
 *
 * Built by plant_fmu/build.py (make fmu) beside the FMUs; not part of any FMU. */
#include <stddef.h>

#ifndef FMI2_STEP_ABI
#define FMI2_STEP_ABI 1 /* bump when step_args changes: plant_fmu/native refuses a library of another layout */
#endif

typedef unsigned int value_reference;
typedef int (*set_real_fn)(void *, const value_reference *, size_t, const double *);
typedef int (*do_step_fn)(void *, double, double, int);
typedef int (*get_real_fn)(void *, const value_reference *, size_t, double *);

typedef struct {
    set_real_fn set_real;
    do_step_fn do_step;
    get_real_fn get_real;
    void *component;
    const value_reference *in_vr;
    size_t n_in;
    const double *in;
    const value_reference *out_vr;
    size_t n_out;
    double *out;
    int call; /* the call made last: 1 fmi2SetReal, 2 fmi2DoStep, 3 fmi2GetReal */
} step_args;

int fmi2_step_abi(void) { return FMI2_STEP_ABI; }

int fmi2_step(step_args *s, double t, double dt) {
    enum { WARNING = 1 };
    int status;
    s->call = 1;
    status = s->set_real(s->component, s->in_vr, s->n_in, s->in);
    if (status > WARNING) return status;
    s->call = 2;
    status = s->do_step(s->component, t, dt, 1);
    if (status > WARNING) return status;
    s->call = 3;
    return s->get_real(s->component, s->out_vr, s->n_out, s->out);
}

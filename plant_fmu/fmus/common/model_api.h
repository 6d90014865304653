/*
 * The interface between a layer (fmi2_cs.c: FMI 2.0 co-simulation and Model Exchange; fmi3_cs.c: FMI 3.0
 * co-simulation) and one model (model.c). It knows no FMI version.
 *
 * Every variable of a model is a Real whose value reference is its index into ModelData.r. A model
 * declares, in its model.h, N_REALS, N_STATES, MODEL_GUID and MODEL_NAME, and provides the
 * functions below. Everything an instance holds is plain data in ModelData, so the FMU state
 * (get/set FMU state, serialization) is a byte copy of it.
 */
#ifndef MODEL_API_H
#define MODEL_API_H

#include "model.h"

typedef enum { KIND_PARAMETER, KIND_INPUT, KIND_OUTPUT } VariableKind;

typedef struct {
    double r[N_REALS];   /* all variables, indexed by value reference */
    double x[N_STATES];  /* the continuous state integrated by doStep (Model Exchange: by the importer) */
    double time;         /* s, the next expected communication point (Model Exchange: the current time) */
#ifdef MODEL_MEMORY
    MODEL_MEMORY memory; /* a model's discrete state (delay lines, noise), declared in its model.h */
#endif
} ModelData;

/* What each value reference is: the only ones the environment may set are parameters (before
 * initialization ends) and inputs (any time after instantiation). */
extern const VariableKind model_kinds[N_REALS];

/* The start values of every variable, exactly those of modelDescription.xml. */
void model_set_start_values(ModelData *m);

/* Called when initialization mode ends: the state from the (possibly overridden) parameters.
 * Returns a message for a parameter set that cannot be run, or NULL. */
const char *model_initialize(ModelData *m);

/* Advances m->x by h seconds with the inputs held, then refreshes the outputs. */
void model_do_step(ModelData *m, double h);

/* Computes the outputs in m->r from m->x and the inputs. */
void model_outputs(ModelData *m);

#ifdef MODEL_HAS_DERIVATIVES
/* x' at m->x with the inputs in m->r: what a Model Exchange importer integrates. A model that defines
 * MODEL_HAS_DERIVATIVES in its model.h provides it, and its FMI 2.0 layer then serves Model Exchange too. */
void model_derivatives(const ModelData *m, double dx[N_STATES]);
#endif

#endif

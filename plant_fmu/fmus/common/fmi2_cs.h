/*
 * The interface between the shared FMI 2.0 co-simulation layer (fmi2_cs.c) and one model (model.c).
 *
 * Every variable of a model is a Real whose value reference is its index into ModelData.r. A model
 * declares, in its model.h, N_REALS, N_STATES, MODEL_GUID and MODEL_NAME, and provides the
 * functions below. Everything an instance holds is plain data in ModelData, so the FMU state
 * (fmi2GetFMUstate, serialization) is a byte copy of it.
 */
#ifndef FMI2_CS_H
#define FMI2_CS_H

#include "fmi2Functions.h"
#include "model.h"

typedef enum { KIND_PARAMETER, KIND_INPUT, KIND_OUTPUT } VariableKind;

typedef struct {
    double r[N_REALS];   /* all variables, indexed by value reference */
    double x[N_STATES];  /* the continuous state integrated by doStep */
    double time;         /* s, the next expected communication point */
#ifdef MODEL_MEMORY
    MODEL_MEMORY memory; /* a model's discrete state (delay lines, noise), declared in its model.h */
#endif
} ModelData;

/* What each value reference is: the only ones the environment may set are parameters (before
 * initialization ends) and inputs (any time after instantiation). */
extern const VariableKind model_kinds[N_REALS];

/* The start values of every variable, exactly those of modelDescription.xml. */
void model_set_start_values(ModelData *m);

/* Called at fmi2ExitInitializationMode: the state from the (possibly overridden) parameters.
 * Returns a message for a parameter set that cannot be run, or NULL. */
const char *model_initialize(ModelData *m);

/* Advances m->x by h seconds with the inputs held, then refreshes the outputs. */
void model_do_step(ModelData *m, double h);

/* Computes the outputs in m->r from m->x and the inputs. */
void model_outputs(ModelData *m);

#endif

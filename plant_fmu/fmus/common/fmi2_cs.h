/*
 * The shared FMI 2.0 layer (fmi2_cs.c) on top of the model interface (model_api.h). The model
 * interface used to live here; a model.c that includes this header still gets all of it.
 */
#ifndef FMI2_CS_H
#define FMI2_CS_H

#include "fmi2Functions.h"
#include "model_api.h"

#endif

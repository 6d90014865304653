/*
 * Double integrator r'' = u_a: the plant for which the approximate-simulation bound 2 v_max / k is
 * a theorem (shared/MATH.md, "Interface of the approximate simulation relation").
 * Value references are indices into ModelData.r and must match modelDescription.xml.
 */
#ifndef DOUBLE_INTEGRATOR_MODEL_H
#define DOUBLE_INTEGRATOR_MODEL_H

#define MODEL_NAME "double_integrator"
#define MODEL_GUID "{9b2e6d1a-7f3c-4e8b-b1d4-2a6c8e0f5d02}"

enum {
    /* inputs */
    VR_AX_CMD, VR_AY_CMD, VR_AZ_CMD,
    /* outputs */
    VR_X, VR_Y, VR_Z, VR_VX, VR_VY, VR_VZ,
    /* parameters */
    VR_X0, VR_Y0, VR_Z0, VR_VX0, VR_VY0, VR_VZ0,
    N_REALS
};

/* state: position (3), velocity (3) */
#define N_STATES 6

/* x' is given (model_derivatives), so the FMI 2.0 layer serves Model Exchange too */
#define MODEL_HAS_DERIVATIVES

#endif

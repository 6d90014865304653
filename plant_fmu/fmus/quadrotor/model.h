/*
 * Quadrotor: Corke's rigid body (mdl_quadrotor.m), the transformation T from a world-frame
 * acceleration command to attitude and thrust (thesis section 5.2), and the feedback-linearized
 * attitude controller (thesis section 2.2). Formulas: shared/MATH.md.
 * Value references are indices into ModelData.r and must match modelDescription.xml.
 */
#ifndef QUADROTOR_MODEL_H
#define QUADROTOR_MODEL_H

#define MODEL_NAME "quadrotor"
#define MODEL_GUID "{5c0f3f4e-8a1d-4c1b-9a53-3f1e2d7b6a01}"

enum {
    /* inputs */
    VR_AX_CMD, VR_AY_CMD, VR_AZ_CMD, VR_YAW_CMD,
    /* outputs */
    VR_X, VR_Y, VR_Z, VR_VX, VR_VY, VR_VZ, VR_PHI, VR_THETA, VR_PSI, VR_P, VR_Q, VR_R, VR_THRUST,
    VR_PHI_DES, VR_THETA_DES,
    /* parameters */
    VR_MASS, VR_IXX, VR_IYY, VR_IZZ, VR_ARM_LENGTH, VR_G, VR_K_ROLL, VR_K_PITCH, VR_K_YAW,
    VR_W_ROLL, VR_W_PITCH, VR_W_YAW, VR_THRUST_TO_WEIGHT, VR_TILT_MAX, VR_X0, VR_Y0, VR_Z0,
    VR_VX0, VR_VY0, VR_VZ0, VR_PSI0, VR_SUBSTEP,
    N_REALS
};

/* state: position (3), velocity (3), Euler angles phi, theta, psi (3), body rates p, q, r (3) */
#define N_STATES 12

#endif

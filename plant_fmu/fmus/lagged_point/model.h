/*
 * A point mass behind a first-order acceleration lag, with names unlike the contract's: the "foreign" FMU
 * of the plant-swap tests (issue 11). Inputs acc_x/y/z (m/s^2), outputs pos_* (m) and vel_* (m/s),
 * parameters tau (s) and start_x ... start_vz. Value references are indices into ModelData.r and must
 * match the model descriptions (modelDescription_unplaced.xml leaves the start parameters out).
 */
#ifndef LAGGED_POINT_MODEL_H
#define LAGGED_POINT_MODEL_H

#define MODEL_NAME "lagged_point"
#define MODEL_GUID "{4c1f7a92-3e5b-4d08-9a6e-7b2d5c8e1f34}"

enum {
    /* inputs */
    VR_ACC_X, VR_ACC_Y, VR_ACC_Z,
    /* outputs */
    VR_POS_X, VR_POS_Y, VR_POS_Z, VR_VEL_X, VR_VEL_Y, VR_VEL_Z,
    /* parameters */
    VR_TAU, VR_START_X, VR_START_Y, VR_START_Z, VR_START_VX, VR_START_VY, VR_START_VZ,
    N_REALS
};

/* state: position (3), velocity (3), acceleration (3) */
#define N_STATES 9

#endif

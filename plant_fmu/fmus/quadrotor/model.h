/*
 * Quadrotor: Corke's rigid body (mdl_quadrotor.m), the transformation T from a world-frame
 * acceleration command to attitude and thrust (thesis section 5.2), and the feedback-linearized
 * attitude controller (thesis section 2.2). Formulas: shared/MATH.md.
 * Optional realism, every part off at its default: four rotors with first-order motors and speed
 * limits, a transport delay and a first-order lag on the command path, and wind (a mean plus seeded
 * turbulence) acting through aerodynamic drag.
 * Value references are indices into ModelData.r and must match modelDescription.xml.
 */
#ifndef QUADROTOR_MODEL_H
#define QUADROTOR_MODEL_H

#include <stdint.h>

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
    /* parameters of the actuators, the command path and the wind (appended: earlier references kept) */
    VR_ROTOR_DYNAMICS, VR_MOTOR_TAU, VR_THRUST_COEFF, VR_TORQUE_COEFF, VR_ROTOR_SPEED_MIN,
    VR_ROTOR_SPEED_MAX, VR_COMMAND_DELAY, VR_COMMAND_LAG, VR_WIND_X, VR_WIND_Y, VR_WIND_Z,
    VR_TURB_SIGMA_X, VR_TURB_SIGMA_Y, VR_TURB_SIGMA_Z, VR_TURB_LENGTH_X, VR_TURB_LENGTH_Y,
    VR_TURB_LENGTH_Z, VR_TURB_SPEED, VR_WIND_SEED, VR_DRAG_COEFF,
    /* outputs: the air velocity at the vehicle */
    VR_WIND_VX, VR_WIND_VY, VR_WIND_VZ,
    N_REALS
};

/* state: position (3), velocity (3), Euler angles phi, theta, psi (3), body rates p, q, r (3),
 * rotor speeds (4, rad/s, used with rotor_dynamics), lagged acceleration command (3, m/s^2, used with
 * command_lag) */
#define N_RIGID 12
#define X_ROTOR 12
#define X_LAG 16
#define N_STATES 19

/* the command delay line holds one command (ax, ay, az, yaw) per RK4 sub-step */
#define DELAY_CAPACITY 2000

typedef struct {
    double delay_line[DELAY_CAPACITY][4]; /* commands of the last delay sub-steps, a ring */
    long delay_steps;                     /* the delay in sub-steps, round(command_delay / substep) */
    long delay_head;                      /* the slot written next (and holding the oldest command) */
    double command[4];                    /* the command acting over the current sub-step */
    double turbulence[3];                 /* m/s, world x, y, z */
    double wind[3];                       /* m/s, mean plus turbulence over the current sub-step */
    uint64_t rng;                         /* splitmix64 state of the turbulence */
} QuadrotorMemory;

#define MODEL_MEMORY QuadrotorMemory

#endif

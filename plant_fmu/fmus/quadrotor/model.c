/*
 * Quadrotor dynamics and its on-board control, integrated with fixed-step RK4.
 * World frame ENU (z up); R = Rz(psi) Rx(phi) Ry(theta), body to world (shared/MATH.md).
 */
#include <math.h>

#include "fmi2_cs.h"

#define PI 3.14159265358979323846

const VariableKind model_kinds[N_REALS] = {
    KIND_INPUT, KIND_INPUT, KIND_INPUT, KIND_INPUT,
    KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT,
    KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT,
    KIND_OUTPUT,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
};

void model_set_start_values(ModelData *m) {
    double *r = m->r;
    r[VR_MASS] = 4.0;                       /* kg */
    r[VR_IXX] = 0.082;                      /* kg m^2 */
    r[VR_IYY] = 0.082;                      /* kg m^2 */
    r[VR_IZZ] = 0.149;                      /* kg m^2 */
    r[VR_ARM_LENGTH] = 0.315;               /* m */
    r[VR_G] = 9.81;                         /* m/s^2 */
    r[VR_K_ROLL] = -80.0;                   /* 1/s */
    r[VR_K_PITCH] = -80.0;                  /* 1/s */
    r[VR_K_YAW] = -80.0;                    /* 1/s */
    r[VR_W_ROLL] = 414.51;                  /* N/rad */
    r[VR_W_PITCH] = 414.51;                 /* N/rad */
    r[VR_W_YAW] = 237.3;                    /* N m/rad */
    r[VR_THRUST_TO_WEIGHT] = 2.0;           /* 1 */
    r[VR_TILT_MAX] = 35.0 * PI / 180.0;     /* rad */
    r[VR_SUBSTEP] = 0.001;                  /* s */
    /* inputs, outputs and initial state start at 0 (calloc / memset) */
}

const char *model_initialize(ModelData *m) {
    const double *r = m->r;
    if (!(r[VR_MASS] > 0.0)) return "mass must be positive";
    if (!(r[VR_IXX] > 0.0 && r[VR_IYY] > 0.0 && r[VR_IZZ] > 0.0)) return "inertias must be positive";
    if (!(r[VR_ARM_LENGTH] > 0.0)) return "arm_length must be positive";
    if (!(r[VR_THRUST_TO_WEIGHT] >= 1.0)) return "thrust_to_weight must be at least 1";
    if (!(r[VR_TILT_MAX] > 0.0 && r[VR_TILT_MAX] < PI / 2.0)) return "tilt_max must be in (0, pi/2)";
    if (!(r[VR_SUBSTEP] > 0.0)) return "substep must be positive";
    double *x = m->x;
    x[0] = r[VR_X0]; x[1] = r[VR_Y0]; x[2] = r[VR_Z0];
    x[3] = r[VR_VX0]; x[4] = r[VR_VY0]; x[5] = r[VR_VZ0];
    x[6] = 0.0; x[7] = 0.0; x[8] = r[VR_PSI0];
    x[9] = 0.0; x[10] = 0.0; x[11] = 0.0;
    return 0;
}

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static double wrap_angle(double a) { return atan2(sin(a), cos(a)); }

typedef struct {
    double phi_des, theta_des; /* rad */
    double thrust;             /* N, u1 */
    double torque[3];          /* N m, (L u2, L u3, u4) */
} Actuation;

/* Transformation T (MATH.md "Transformation T") and the attitude controller (MATH.md "Feedback-
 * linearized attitude control"), evaluated on the current state so the loop is continuous. */
static void actuation(const double *r, const double *x, Actuation *out) {
    const double m = r[VR_MASS], g = r[VR_G], L = r[VR_ARM_LENGTH];
    const double Ixx = r[VR_IXX], Iyy = r[VR_IYY], Izz = r[VR_IZZ];
    const double tilt_max = r[VR_TILT_MAX];
    const double phi = x[6], theta = x[7], psi = x[8], p = x[9], q = x[10], rr = x[11];

    /* desired force direction, expressed in the yaw-rotated frame: f' = Rz(-psi) f */
    const double fx = r[VR_AX_CMD], fy = r[VR_AY_CMD], fz = r[VR_AZ_CMD] + g;
    const double cpsi = cos(psi), spsi = sin(psi);
    const double fxp = cpsi * fx + spsi * fy;
    const double fyp = -spsi * fx + cpsi * fy;
    double phi_des = clamp(atan2(-fyp, fz), -tilt_max, tilt_max);
    double theta_des = clamp(atan2(fxp * cos(phi_des), fz), -tilt_max, tilt_max);

    /* u1 with the current angles (the thesis's choice, for z stability) */
    const double tilt = fmax(cos(phi) * cos(theta), cos(tilt_max));
    const double u1 = clamp(m * fz / tilt, 0.0, r[VR_THRUST_TO_WEIGHT] * m * g);

    const double u2 = (Ixx / L) * (r[VR_K_ROLL] * p - q * rr * (Iyy - Izz) / Ixx) + r[VR_W_ROLL] * (phi_des - phi);
    const double u3 = (Iyy / L) * (r[VR_K_PITCH] * q - p * rr * (Izz - Ixx) / Iyy) + r[VR_W_PITCH] * (theta_des - theta);
    const double u4 = Izz * (r[VR_K_YAW] * rr - p * q * (Ixx - Iyy) / Izz) + r[VR_W_YAW] * wrap_angle(r[VR_YAW_CMD] - psi);

    out->phi_des = phi_des;
    out->theta_des = theta_des;
    out->thrust = u1;
    out->torque[0] = L * u2;
    out->torque[1] = L * u3;
    out->torque[2] = u4;
}

/* MATH.md "Plant dynamics": m r'' = -m g e3 + u1 R e3; I w' = tau - w x (I w); Z-X-Y Euler rates. */
static void derivatives(const double *r, const double *x, double *dx) {
    Actuation a;
    actuation(r, x, &a);
    const double m = r[VR_MASS], g = r[VR_G];
    const double Ixx = r[VR_IXX], Iyy = r[VR_IYY], Izz = r[VR_IZZ];
    const double phi = x[6], theta = x[7], psi = x[8], p = x[9], q = x[10], rr = x[11];
    const double cphi = cos(phi), sphi = sin(phi), cth = cos(theta), sth = sin(theta);
    const double cpsi = cos(psi), spsi = sin(psi);

    const double thrust_acc = a.thrust / m;
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    dx[3] = thrust_acc * (cpsi * sth + spsi * sphi * cth);
    dx[4] = thrust_acc * (spsi * sth - cpsi * sphi * cth);
    dx[5] = thrust_acc * (cphi * cth) - g;

    const double psi_dot = (-sth * p + cth * rr) / cphi;
    dx[6] = cth * p + sth * rr;
    dx[7] = q - sphi * psi_dot;
    dx[8] = psi_dot;

    dx[9] = (a.torque[0] - q * rr * (Izz - Iyy)) / Ixx;
    dx[10] = (a.torque[1] - p * rr * (Ixx - Izz)) / Iyy;
    dx[11] = (a.torque[2] - p * q * (Iyy - Ixx)) / Izz;
}

void model_do_step(ModelData *m, double h) {
    long n = lround(h / m->r[VR_SUBSTEP]);
    if (n < 1) n = 1;
    const double dt = h / (double)n;
    double *x = m->x;
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], tmp[N_STATES];
    for (long s = 0; s < n; s++) {
        derivatives(m->r, x, k1);
        for (int i = 0; i < N_STATES; i++) tmp[i] = x[i] + 0.5 * dt * k1[i];
        derivatives(m->r, tmp, k2);
        for (int i = 0; i < N_STATES; i++) tmp[i] = x[i] + 0.5 * dt * k2[i];
        derivatives(m->r, tmp, k3);
        for (int i = 0; i < N_STATES; i++) tmp[i] = x[i] + dt * k3[i];
        derivatives(m->r, tmp, k4);
        for (int i = 0; i < N_STATES; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    model_outputs(m);
}

void model_outputs(ModelData *m) {
    double *r = m->r;
    const double *x = m->x;
    for (int i = 0; i < N_STATES; i++) r[VR_X + i] = x[i];
    Actuation a;
    actuation(r, x, &a);
    r[VR_THRUST] = a.thrust;
    r[VR_PHI_DES] = a.phi_des;
    r[VR_THETA_DES] = a.theta_des;
}

/*
 * Quadrotor dynamics and its on-board control, integrated with fixed-step RK4.
 * World frame ENU (z up); R = Rz(psi) Rx(phi) Ry(theta), body to world (shared/MATH.md).
 */
#include <math.h>
#include <string.h>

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
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
    KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER, KIND_PARAMETER,
    KIND_PARAMETER, KIND_PARAMETER,
    KIND_OUTPUT, KIND_OUTPUT, KIND_OUTPUT,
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
    /* Actuators (off by default: the ideal plant). Corke's mdl_quadrotor: b, k and the 5..1000 rad/s
     * rotor speed range; the motor time constant is the slower of RotorS's two (Furrer et al. 2016,
     * timeConstantDown = 0.025 s, timeConstantUp = 0.0125 s, as on PX4's Gazebo multicopters). */
    r[VR_ROTOR_DYNAMICS] = 0.0;             /* 0 ideal actuation, 1 four rotors */
    r[VR_MOTOR_TAU] = 0.025;                /* s */
    r[VR_THRUST_COEFF] = 1.3234e-5;         /* N/(rad/s)^2 */
    r[VR_TORQUE_COEFF] = 1.0697e-7;         /* N m/(rad/s)^2 */
    r[VR_ROTOR_SPEED_MIN] = 5.0;            /* rad/s */
    r[VR_ROTOR_SPEED_MAX] = 1000.0;         /* rad/s */
    r[VR_COMMAND_DELAY] = 0.0;              /* s */
    r[VR_COMMAND_LAG] = 0.0;                /* s */
    /* wind (none by default); the scale lengths are MIL-F-8785C's low-altitude ones at its 10 ft floor */
    r[VR_TURB_LENGTH_X] = 23.0;             /* m */
    r[VR_TURB_LENGTH_Y] = 23.0;             /* m */
    r[VR_TURB_LENGTH_Z] = 3.05;             /* m */
    r[VR_TURB_SPEED] = 3.0;                 /* m/s */
    /* inputs, outputs and initial state start at 0 (calloc / memset) */
}

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static double wrap_angle(double a) { return atan2(sin(a), cos(a)); }

typedef struct {
    double phi_des, theta_des; /* rad */
    double thrust;             /* N, u1 */
    double torque[3];          /* N m, (L u2, L u3, u4) */
} Actuation;

/* ---- the command path: transport delay (a ring of sub-step commands), then a first-order lag ---- */

static long delay_steps(const double *r) { return lround(r[VR_COMMAND_DELAY] / r[VR_SUBSTEP]); }

/* Shift the delay line by one sub-step: the command that acts over it is the one set delay_steps
 * sub-steps ago (the inputs themselves without a delay). */
static void advance_command(ModelData *m) {
    QuadrotorMemory *mem = &m->memory;
    const double *now = &m->r[VR_AX_CMD];
    if (mem->delay_steps == 0) {
        for (int i = 0; i < 4; i++) mem->command[i] = now[i];
        return;
    }
    double *slot = mem->delay_line[mem->delay_head];
    for (int i = 0; i < 4; i++) {
        mem->command[i] = slot[i];
        slot[i] = now[i];
    }
    mem->delay_head = (mem->delay_head + 1) % mem->delay_steps;
}

/* ---- wind: mean plus turbulence, each axis a first-order Gauss-Markov process ---- */

static uint64_t splitmix64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* A standard normal sample (Box-Muller on two uniforms in (0, 1]). */
static double normal(uint64_t *s) {
    const double u1 = ((double)(splitmix64(s) >> 11) + 1.0) * 0x1.0p-53;
    const double u2 = (double)(splitmix64(s) >> 11) * 0x1.0p-53;
    return sqrt(-2.0 * log(u1)) * cos(2.0 * PI * u2);
}

static int has_turbulence(const double *r) {
    return r[VR_TURB_SIGMA_X] > 0.0 || r[VR_TURB_SIGMA_Y] > 0.0 || r[VR_TURB_SIGMA_Z] > 0.0;
}

/* Advance the turbulence by dt with the exact discretization of the Dryden longitudinal form
 * H(s) = sigma sqrt(2 L / (pi V)) / (1 + (L / V) s) (MIL-F-8785C), applied on each world axis:
 * w <- phi w + sigma sqrt(1 - phi^2) n, phi = exp(-V dt / L), n ~ N(0, 1): stationary standard deviation
 * sigma and correlation time L / V at any dt. Then the air velocity is the mean wind plus it. */
static void advance_wind(ModelData *m, double dt) {
    const double *r = m->r;
    QuadrotorMemory *mem = &m->memory;
    if (has_turbulence(r)) {
        for (int i = 0; i < 3; i++) {
            const double sigma = r[VR_TURB_SIGMA_X + i];
            const double phi = exp(-r[VR_TURB_SPEED] * dt / r[VR_TURB_LENGTH_X + i]);
            mem->turbulence[i] = phi * mem->turbulence[i] + sigma * sqrt(1.0 - phi * phi) * normal(&mem->rng);
        }
    }
    for (int i = 0; i < 3; i++) mem->wind[i] = r[VR_WIND_X + i] + mem->turbulence[i];
}

static const char *check_realism(const double *r) {
    if (!(r[VR_ROTOR_DYNAMICS] == 0.0 || r[VR_ROTOR_DYNAMICS] == 1.0)) return "rotor_dynamics must be 0 or 1";
    if (!(r[VR_MOTOR_TAU] >= 0.0 && r[VR_MOTOR_TAU] <= 1.0)) return "motor_tau must be in [0, 1] s";
    if (!(r[VR_THRUST_COEFF] > 0.0 && r[VR_TORQUE_COEFF] > 0.0)) return "thrust_coefficient and torque_coefficient must be positive";
    if (!(r[VR_ROTOR_SPEED_MIN] >= 0.0 && r[VR_ROTOR_SPEED_MAX] > r[VR_ROTOR_SPEED_MIN]))
        return "rotor speeds must satisfy 0 <= rotor_speed_min < rotor_speed_max";
    if (!(r[VR_COMMAND_DELAY] >= 0.0 && delay_steps(r) <= DELAY_CAPACITY))
        return "command_delay must be >= 0 and at most 2000 sub-steps";
    if (!(r[VR_COMMAND_LAG] >= 0.0 && r[VR_COMMAND_LAG] <= 10.0)) return "command_lag must be in [0, 10] s";
    for (int i = 0; i < 3; i++) {
        if (!(fabs(r[VR_WIND_X + i]) <= 50.0)) return "wind_x, wind_y and wind_z must be in [-50, 50] m/s";
        if (!(r[VR_TURB_SIGMA_X + i] >= 0.0 && r[VR_TURB_SIGMA_X + i] <= 20.0))
            return "turb_sigma_x, turb_sigma_y and turb_sigma_z must be in [0, 20] m/s";
        if (!(r[VR_TURB_LENGTH_X + i] > 0.0)) return "turb_length_x, turb_length_y and turb_length_z must be positive";
    }
    if (!(r[VR_TURB_SPEED] > 0.0)) return "turb_speed must be positive";
    const double seed = r[VR_WIND_SEED];
    if (!(seed >= 0.0 && seed <= 9007199254740992.0 && floor(seed) == seed))
        return "wind_seed must be an integer in [0, 2^53]";
    if (!(r[VR_DRAG_COEFF] >= 0.0)) return "drag_coefficient must be >= 0";
    return 0;
}

static void actuation(const double *r, const QuadrotorMemory *mem, const double *x, Actuation *out);

/* The rotor speeds (rad/s) that produce the requested thrust and torques through the mixer of MATH.md
 * "Plant dynamics" (u1 = F1 + F2 + F3 + F4, u2 = F2 - F4, u3 = F3 - F1, u4 = (k/b)(F1 - F2 + F3 - F4)),
 * each clamped to [rotor_speed_min, rotor_speed_max]. */
static void rotor_commands(const double *r, const Actuation *a, double *speed) {
    const double b = r[VR_THRUST_COEFF], k = r[VR_TORQUE_COEFF], L = r[VR_ARM_LENGTH];
    const double u1 = a->thrust, u2 = a->torque[0] / L, u3 = a->torque[1] / L, u4 = a->torque[2];
    const double s13 = 0.5 * (u1 + u4 * b / k), s24 = 0.5 * (u1 - u4 * b / k);
    const double force[4] = {0.5 * (s13 - u3), 0.5 * (s24 + u2), 0.5 * (s13 + u3), 0.5 * (s24 - u2)};
    for (int i = 0; i < 4; i++)
        speed[i] = clamp(sqrt(fmax(force[i], 0.0) / b), r[VR_ROTOR_SPEED_MIN], r[VR_ROTOR_SPEED_MAX]);
}

/* Thrust and torques of four rotors at the given speeds (rad/s): F = b w^2, M = k w^2. */
static void rotor_forces(const double *r, const double *speed, Actuation *a) {
    const double b = r[VR_THRUST_COEFF], k = r[VR_TORQUE_COEFF], L = r[VR_ARM_LENGTH];
    double f[4], q[4];
    for (int i = 0; i < 4; i++) {
        f[i] = b * speed[i] * speed[i];
        q[i] = k * speed[i] * speed[i];
    }
    a->thrust = f[0] + f[1] + f[2] + f[3];
    a->torque[0] = L * (f[1] - f[3]);
    a->torque[1] = L * (f[2] - f[0]);
    a->torque[2] = q[0] - q[1] + q[2] - q[3];
}

static void init_memory(ModelData *m) {
    const double *r = m->r;
    QuadrotorMemory *mem = &m->memory;
    memset(mem, 0, sizeof *mem);
    mem->delay_steps = delay_steps(r);
    for (long i = 0; i < mem->delay_steps; i++)  /* before t0 the command was the one set at t0 */
        for (int j = 0; j < 4; j++) mem->delay_line[i][j] = r[VR_AX_CMD + j];
    for (int j = 0; j < 4; j++) mem->command[j] = r[VR_AX_CMD + j];
    mem->rng = (uint64_t)r[VR_WIND_SEED];
    if (has_turbulence(r))  /* start in the stationary distribution */
        for (int i = 0; i < 3; i++) mem->turbulence[i] = r[VR_TURB_SIGMA_X + i] * normal(&mem->rng);
    for (int i = 0; i < 3; i++) mem->wind[i] = r[VR_WIND_X + i] + mem->turbulence[i];
    double *x = m->x;
    for (int i = 0; i < 3; i++) x[X_LAG + i] = mem->command[i];
    Actuation a;
    actuation(r, mem, x, &a);
    rotor_commands(r, &a, &x[X_ROTOR]);  /* the rotors start at the speeds the first command asks for */
}

const char *model_initialize(ModelData *m) {
    const double *r = m->r;
    if (!(r[VR_MASS] > 0.0)) return "mass must be positive";
    if (!(r[VR_IXX] > 0.0 && r[VR_IYY] > 0.0 && r[VR_IZZ] > 0.0)) return "inertias must be positive";
    if (!(r[VR_ARM_LENGTH] > 0.0)) return "arm_length must be positive";
    if (!(r[VR_THRUST_TO_WEIGHT] >= 1.0)) return "thrust_to_weight must be at least 1";
    if (!(r[VR_TILT_MAX] > 0.0 && r[VR_TILT_MAX] < PI / 2.0)) return "tilt_max must be in (0, pi/2)";
    if (!(r[VR_SUBSTEP] > 0.0)) return "substep must be positive";
    const char *problem = check_realism(r);
    if (problem) return problem;
    double *x = m->x;
    x[0] = r[VR_X0]; x[1] = r[VR_Y0]; x[2] = r[VR_Z0];
    x[3] = r[VR_VX0]; x[4] = r[VR_VY0]; x[5] = r[VR_VZ0];
    x[6] = 0.0; x[7] = 0.0; x[8] = r[VR_PSI0];
    x[9] = 0.0; x[10] = 0.0; x[11] = 0.0;
    init_memory(m);
    return 0;
}


/* Transformation T (MATH.md "Transformation T") and the attitude controller (MATH.md "Feedback-
 * linearized attitude control"), evaluated on the current state so the loop is continuous. The command
 * is the delayed one, and the lagged one when command_lag > 0. */
static void actuation(const double *r, const QuadrotorMemory *mem, const double *x, Actuation *out) {
    const double m = r[VR_MASS], g = r[VR_G], L = r[VR_ARM_LENGTH];
    const double Ixx = r[VR_IXX], Iyy = r[VR_IYY], Izz = r[VR_IZZ];
    const double tilt_max = r[VR_TILT_MAX];
    const double phi = x[6], theta = x[7], psi = x[8], p = x[9], q = x[10], rr = x[11];
    const double *cmd = r[VR_COMMAND_LAG] > 0.0 ? &x[X_LAG] : mem->command;

    /* desired force direction, expressed in the yaw-rotated frame: f' = Rz(-psi) f */
    const double fx = cmd[0], fy = cmd[1], fz = cmd[2] + g;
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
    const double u4 = Izz * (r[VR_K_YAW] * rr - p * q * (Ixx - Iyy) / Izz) + r[VR_W_YAW] * wrap_angle(mem->command[3] - psi);

    out->phi_des = phi_des;
    out->theta_des = theta_des;
    out->thrust = u1;
    out->torque[0] = L * u2;
    out->torque[1] = L * u3;
    out->torque[2] = u4;
}

/* The thrust and torques that act: as requested (ideal), or those of the rotors, whose speeds follow the
 * mixer's commands with the motor time constant (or at once when it is 0); dw, the rotor accelerations. */
static void applied(const double *r, const double *x, const Actuation *requested, Actuation *out, double *dw) {
    *out = *requested;
    for (int i = 0; i < 4; i++) dw[i] = 0.0;
    if (r[VR_ROTOR_DYNAMICS] == 0.0) return;
    double speed[4];
    rotor_commands(r, requested, speed);
    if (r[VR_MOTOR_TAU] > 0.0) {
        for (int i = 0; i < 4; i++) {
            dw[i] = (speed[i] - x[X_ROTOR + i]) / r[VR_MOTOR_TAU];
            speed[i] = x[X_ROTOR + i];
        }
    }
    rotor_forces(r, speed, out);
}

/* MATH.md "Plant dynamics": m r'' = -m g e3 + u1 R e3 + F_air; I w' = tau - w x (I w); Z-X-Y Euler rates.
 * F_air = c |w_air - r'| (w_air - r'), quadratic drag on the velocity of the air relative to the vehicle,
 * only when drag_coefficient c > 0. */
static void derivatives(const ModelData *md, const double *x, double *dx) {
    const double *r = md->r;
    const QuadrotorMemory *mem = &md->memory;
    Actuation requested, a;
    actuation(r, mem, x, &requested);
    applied(r, x, &requested, &a, &dx[X_ROTOR]);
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
    if (r[VR_DRAG_COEFF] > 0.0) {
        const double rel[3] = {mem->wind[0] - x[3], mem->wind[1] - x[4], mem->wind[2] - x[5]};
        const double speed = sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]);
        for (int i = 0; i < 3; i++) dx[3 + i] += r[VR_DRAG_COEFF] * speed * rel[i] / m;
    }

    const double psi_dot = (-sth * p + cth * rr) / cphi;
    dx[6] = cth * p + sth * rr;
    dx[7] = q - sphi * psi_dot;
    dx[8] = psi_dot;

    dx[9] = (a.torque[0] - q * rr * (Izz - Iyy)) / Ixx;
    dx[10] = (a.torque[1] - p * rr * (Ixx - Izz)) / Iyy;
    dx[11] = (a.torque[2] - p * q * (Iyy - Ixx)) / Izz;

    for (int i = 0; i < 3; i++)
        dx[X_LAG + i] = r[VR_COMMAND_LAG] > 0.0 ? (mem->command[i] - x[X_LAG + i]) / r[VR_COMMAND_LAG] : 0.0;
}

/* Each RK4 sub-step first shifts the command delay line and the wind by one sub-step; both are held
 * over the sub-step. */
void model_do_step(ModelData *m, double h) {
    long n = lround(h / m->r[VR_SUBSTEP]);
    if (n < 1) n = 1;
    const double dt = h / (double)n;
    double *x = m->x;
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], tmp[N_STATES];
    for (long s = 0; s < n; s++) {
        advance_command(m);
        advance_wind(m, dt);
        derivatives(m, x, k1);
        for (int i = 0; i < N_STATES; i++) tmp[i] = x[i] + 0.5 * dt * k1[i];
        derivatives(m, tmp, k2);
        for (int i = 0; i < N_STATES; i++) tmp[i] = x[i] + 0.5 * dt * k2[i];
        derivatives(m, tmp, k3);
        for (int i = 0; i < N_STATES; i++) tmp[i] = x[i] + dt * k3[i];
        derivatives(m, tmp, k4);
        for (int i = 0; i < N_STATES; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    model_outputs(m);
}

/* The outputs; thrust is the thrust that acts (the rotors' with rotor_dynamics). */
void model_outputs(ModelData *m) {
    double *r = m->r;
    const double *x = m->x;
    for (int i = 0; i < N_RIGID; i++) r[VR_X + i] = x[i];
    Actuation requested, a;
    double dw[4];
    actuation(r, &m->memory, x, &requested);
    applied(r, x, &requested, &a, dw);
    r[VR_THRUST] = a.thrust;
    r[VR_PHI_DES] = requested.phi_des;
    r[VR_THETA_DES] = requested.theta_des;
    for (int i = 0; i < 3; i++) r[VR_WIND_VX + i] = m->memory.wind[i];
}

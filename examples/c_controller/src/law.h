/*
 * The control law: posture hold plus ankle pitch and roll feedback against the slope under the
 * feet, from the trunk attitude (a complementary filter of the chest gyro and accelerometer)
 * and the encoders. Portable C99; examples/python_controller/hoap3_ctl.py is the same law in
 * Python, number for number.
 *
 * Frames and signs: the IMU is in the CHEST frame (x forward, y left, z up along the trunk);
 * the trunk attitude relative to gravity is R = Rx(roll) Ry(pitch), the ramp's convention:
 * pitch > 0 leaning forward, roll > 0 leaning left. All angles rad, rates rad/s.
 *   accelerometer (specific force f): pitch = atan2(-f_x, f_z), roll = atan2(f_y, sqrt(f_x^2 +
 *   f_z^2)); gyro: pitch rate w_y, roll rate w_x cos(pitch) + w_z sin(pitch);
 *   filter: angle <- a (angle + rate dt) + (1 - a) angle_accel, a = tau_s / (tau_s + dt_accel),
 *   started from the first accelerometer sample.
 * The trunk's angles on the feet, from the encoders (HOAP-3 joint axes, mean of both legs):
 *   pitch_feet = q_CHEST - (q_LFE + q_KN + q_AFE),   roll_feet = -(q_LAA + q_AAA).
 * The slope under the feet is attitude - angle on the feet, low-passed (slope_tau_s). The law
 * holds the posture of the first packet that has an accelerometer sample (at cycle 0 the robot
 * is still) and takes the slope then as the reference; from the next packet on
 *   u_pitch = kp_pitch (slope_pitch - ref)  on both ankle pitch joints (AFE; + leans back),
 *   u_roll  = kp_roll  (slope_roll - ref)   on both ankle roll joints (AAA) and, negated, both
 *                                           hip roll joints (LAA): the legs lean uphill as a
 *                                           parallelogram, the feet keep their relative pose,
 * each clipped to +-max_offset_rad. kp = 1: the trunk keeps its attitude while the ramp tilts.
 * The offsets move the attitude and the angle on the feet alike, so the slope estimate does
 * not feed back through the servos (but for the feet rocking on their edges: the low-pass
 * keeps that loop slow). The law is linear: a controller restarted on a running robot holds
 * what the previous one commanded, from the slope of that moment, and continues the same
 * command. Joints a profile does not carry are left out (classic: no pitch joints).
 */
#ifndef HIL_LAW_H
#define HIL_LAW_H

#include <stdint.h>

#include "profile.h"

struct law_gains {
    double kp_pitch;       /* rad of ankle pitch per rad of ramp pitch */
    double kp_roll;        /* rad of leg lean (ankle and hip roll) per rad of ramp roll */
    double tau_s;          /* complementary filter time constant */
    double slope_tau_s;    /* low-pass of the slope estimate */
    double max_offset_rad; /* limit of each offset */
};

/* The defaults (README): kp 1 (full compensation), tau 0.5 s, slope low-pass 0.3 s. */
void law_default_gains(struct law_gains *g);

enum law_state { LAW_STARTING = 0, LAW_RUNNING = 1 };

struct law {
    const struct profile *p;
    struct law_gains g;
    double cycle_s;
    int j_afe[2], j_aaa[2], j_laa[2], j_lfe[2], j_kn[2], j_chest; /* -1: not on the bus */
    int has_pitch, has_roll;
    int started, have_att, ref_set;
    uint32_t last_cycle, last_accel_cycle;
    int16_t q_hold[PROFILE_MAX_JOINTS];
    double roll_rad, pitch_rad;             /* trunk attitude estimate */
    double slope_pitch_rad, slope_roll_rad; /* low-passed slope under the feet */
    double pitch_ref_rad, roll_ref_rad;     /* slope at the start */
    double u_pitch_rad, u_roll_rad;         /* last offsets */
};

void law_init(struct law *l, const struct profile *p, const struct law_gains *g);

/* Forget the robot (a new run: hold the next packet's posture, take a new reference). */
void law_reset(struct law *l);

/*
 * One cycle: the complete sensor packet of cycle k (k after the previous call's, modulo 2^32)
 * -> the joint targets q_cmd (counts, bus order). Returns enum law_state.
 */
int law_step(struct law *l, uint32_t k, const struct sensors *s, int16_t *q_cmd);

#endif

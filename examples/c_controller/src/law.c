/* Posture hold + ankle feedback against the slope under the feet; see law.h. */
#include <math.h>

#include "law.h"

#define MAX_GAP_CYCLES 50u /* a longer gap integrates as this many cycles */

void law_default_gains(struct law_gains *g)
{
    g->kp_pitch = 1.0;
    g->kp_roll = 1.0;
    g->tau_s = 0.5;
    g->slope_tau_s = 0.3;
    g->max_offset_rad = 25.0 * 3.14159265358979323846 / 180.0;
}

void law_init(struct law *l, const struct profile *p, const struct law_gains *g)
{
    static const char *const afe[2] = {"R_AFE", "L_AFE"}; /* ankle pitch */
    static const char *const aaa[2] = {"R_AAA", "L_AAA"}; /* ankle roll */
    static const char *const laa[2] = {"R_LAA", "L_LAA"}; /* hip roll */
    static const char *const lfe[2] = {"R_LFE", "L_LFE"}; /* hip pitch */
    static const char *const kn[2] = {"R_KN", "L_KN"};    /* knee */
    int i;
    l->p = p;
    l->g = *g;
    l->cycle_s = p->cycle_us * 1e-6;
    l->has_pitch = l->has_roll = 1;
    for (i = 0; i < 2; i++) {
        l->j_afe[i] = profile_joint(p, afe[i]);
        l->j_aaa[i] = profile_joint(p, aaa[i]);
        l->j_laa[i] = profile_joint(p, laa[i]);
        l->j_lfe[i] = profile_joint(p, lfe[i]);
        l->j_kn[i] = profile_joint(p, kn[i]);
        if (l->j_afe[i] < 0 || l->j_lfe[i] < 0 || l->j_kn[i] < 0) {
            l->has_pitch = 0;
        }
        if (l->j_aaa[i] < 0 || l->j_laa[i] < 0) {
            l->has_roll = 0;
        }
    }
    l->j_chest = profile_joint(p, "CHEST");
    law_reset(l);
}

void law_reset(struct law *l)
{
    int j;
    l->started = l->have_att = l->ref_set = 0;
    l->last_cycle = l->last_accel_cycle = 0;
    for (j = 0; j < PROFILE_MAX_JOINTS; j++) {
        l->q_hold[j] = 0;
    }
    l->roll_rad = l->pitch_rad = 0.0;
    l->slope_pitch_rad = l->slope_roll_rad = 0.0;
    l->pitch_ref_rad = l->roll_ref_rad = 0.0;
    l->u_pitch_rad = l->u_roll_rad = 0.0;
}

static double clip(double v, double lim)
{
    return v > lim ? lim : (v < -lim ? -lim : v);
}

static int16_t offset(const struct law *l, int16_t hold, double u_rad)
{
    return l->p->q_counts(l->p->q_rad(hold) + u_rad);
}

/* The trunk's (pitch, roll) on the feet from the encoders, rad. */
static void on_feet(const struct law *l, const int16_t *q, double *pitch, double *roll)
{
    double (*r)(int16_t) = l->p->q_rad;
    int i;
    *pitch = 0.0;
    *roll = 0.0;
    if (l->has_pitch) {
        double chest = l->j_chest >= 0 ? r(q[l->j_chest]) : 0.0;
        for (i = 0; i < 2; i++) {
            *pitch += 0.5 * (chest - (r(q[l->j_lfe[i]]) + r(q[l->j_kn[i]]) + r(q[l->j_afe[i]])));
        }
    }
    if (l->has_roll) {
        for (i = 0; i < 2; i++) {
            *roll += 0.5 * -(r(q[l->j_laa[i]]) + r(q[l->j_aaa[i]]));
        }
    }
}

int law_step(struct law *l, uint32_t k, const struct sensors *s, int16_t *q_cmd)
{
    const struct profile *p = l->p;
    double dt_s = 0.0, feet_pitch, feet_roll;
    int j, i;
    if (!l->started) {
        l->started = 1;
        l->last_cycle = k;
        for (j = 0; j < p->n_joints; j++) {
            l->q_hold[j] = s->q[j];
        }
    } else {
        uint32_t gap = k - l->last_cycle;
        dt_s = (gap > MAX_GAP_CYCLES ? MAX_GAP_CYCLES : gap) * l->cycle_s;
        l->last_cycle = k;
    }
    if ((s->fields & FIELD_GYRO) && l->have_att) {
        double wx = p->gyro_radps(s->gyro[0]);
        double wy = p->gyro_radps(s->gyro[1]);
        double wz = p->gyro_radps(s->gyro[2]);
        l->pitch_rad += wy * dt_s;
        l->roll_rad += (wx * cos(l->pitch_rad) + wz * sin(l->pitch_rad)) * dt_s;
    }
    if (s->fields & FIELD_ACCEL) {
        double ax = p->accel_mps2(s->accel[0]);
        double ay = p->accel_mps2(s->accel[1]);
        double az = p->accel_mps2(s->accel[2]);
        double pitch_acc = atan2(-ax, az);
        double roll_acc = atan2(ay, sqrt(ax * ax + az * az));
        if (!l->have_att) {
            l->have_att = 1;
            l->pitch_rad = pitch_acc;
            l->roll_rad = roll_acc;
        } else {
            uint32_t gap = k - l->last_accel_cycle;
            double dt_a = (gap > MAX_GAP_CYCLES ? MAX_GAP_CYCLES : gap) * l->cycle_s;
            double a = l->g.tau_s / (l->g.tau_s + dt_a);
            l->pitch_rad = a * l->pitch_rad + (1.0 - a) * pitch_acc;
            l->roll_rad = a * l->roll_rad + (1.0 - a) * roll_acc;
        }
        l->last_accel_cycle = k;
    }
    on_feet(l, s->q, &feet_pitch, &feet_roll);
    if (!l->ref_set) {
        l->slope_pitch_rad = l->pitch_rad - feet_pitch;
        l->slope_roll_rad = l->roll_rad - feet_roll;
    } else {
        double b = dt_s / (l->g.slope_tau_s + dt_s);
        l->slope_pitch_rad += b * (l->pitch_rad - feet_pitch - l->slope_pitch_rad);
        l->slope_roll_rad += b * (l->roll_rad - feet_roll - l->slope_roll_rad);
    }
    for (j = 0; j < p->n_joints; j++) {
        q_cmd[j] = l->q_hold[j];
    }
    if (!l->ref_set) {
        if (l->have_att) {
            l->ref_set = 1;
            l->pitch_ref_rad = l->slope_pitch_rad;
            l->roll_ref_rad = l->slope_roll_rad;
        }
        return LAW_STARTING;
    }
    if (l->has_pitch) {
        l->u_pitch_rad =
            clip(l->g.kp_pitch * (l->slope_pitch_rad - l->pitch_ref_rad), l->g.max_offset_rad);
    }
    if (l->has_roll) {
        l->u_roll_rad =
            clip(l->g.kp_roll * (l->slope_roll_rad - l->roll_ref_rad), l->g.max_offset_rad);
    }
    for (i = 0; i < 2; i++) {
        if (l->j_afe[i] >= 0) {
            q_cmd[l->j_afe[i]] = offset(l, l->q_hold[l->j_afe[i]], l->u_pitch_rad);
        }
        if (l->j_aaa[i] >= 0) {
            q_cmd[l->j_aaa[i]] = offset(l, l->q_hold[l->j_aaa[i]], l->u_roll_rad);
        }
        if (l->j_laa[i] >= 0) {
            q_cmd[l->j_laa[i]] = offset(l, l->q_hold[l->j_laa[i]], -l->u_roll_rad);
        }
    }
    return LAW_RUNNING;
}

/*
 * Profile classic (classic CAN, 8-byte frames, 2 ms cycle, the 6 frontal-plane joints): glue
 * between the controller's arrays and the code cantools generated from hoap3_classic.dbc.
 * Non-SYNC frames carry cycle_tag = k mod 64 (the controller unwraps it against the last SYNC).
 */
#include "hoap3_classic.h"
#include "hoap3_classic_schedule.h"
#include "profile.h"

static const char *const classic_joint_names[] = {"R_LAA", "R_AAA", "R_SAA",
                                                  "L_LAA", "L_AAA", "L_SAA"};

#define MSG(NAME, FIELDS)                                                                     \
    {HOAP3_CLASSIC_##NAME##_FRAME_ID, HOAP3_CLASSIC_##NAME##_LENGTH,                          \
     HOAP3_CLASSIC_##NAME##_SENDER,   HOAP3_CLASSIC_##NAME##_GROUP,                           \
     HOAP3_CLASSIC_##NAME##_PERIOD,   HOAP3_CLASSIC_##NAME##_PHASE, FIELDS}

enum {
    I_SYNC, I_CMD_A, I_CMD_B, I_CMD_C, I_FB_A, I_FB_B, I_FB_C, I_GYRO, I_ACCEL,
    I_FSR_A, I_FSR_B, I_FSR_C, I_FSR_D, I_HB, I_STATUS_A, I_STATUS_B, N_MSGS
};

static const struct msg_def classic_msgs[N_MSGS] = {
    MSG(SYNC, 0),
    MSG(JOINT_CMD_A, 0),
    MSG(JOINT_CMD_B, 0),
    MSG(JOINT_CMD_C, 0),
    MSG(JOINT_FB_A, FIELD_Q),
    MSG(JOINT_FB_B, FIELD_Q),
    MSG(JOINT_FB_C, FIELD_Q),
    MSG(IMU_GYRO, FIELD_GYRO),
    MSG(IMU_ACCEL, FIELD_ACCEL),
    MSG(FOOT_FSR_A, FIELD_FSR),
    MSG(FOOT_FSR_B, FIELD_FSR),
    MSG(FOOT_FSR_C, FIELD_FSR),
    MSG(FOOT_FSR_D, FIELD_FSR),
    MSG(CTRL_HEARTBEAT, 0),
    MSG(ROBOT_STATUS_A, 0),
    MSG(ROBOT_STATUS_B, 0),
};

static double q_rad(int16_t c) { return hoap3_classic_joint_fb_a_q_r_laa_decode(c); }
static int16_t q_counts(double rad) { return hoap3_classic_joint_cmd_a_q_r_laa_encode(rad); }
static double gyro_radps(int16_t c) { return hoap3_classic_imu_gyro_gyro_x_decode(c); }
static double accel_mps2(int16_t c) { return hoap3_classic_imu_accel_accel_x_decode(c); }

#define UNPACK(type, fn)                                                                      \
    struct hoap3_classic_##type##_t m;                                                        \
    if (hoap3_classic_##fn##_unpack(&m, d, n) != 0) return -1

static int64_t classic_unpack(int i, const uint8_t *d, struct sensors *s,
                              struct robot_status *st)
{
    size_t n = classic_msgs[i].length;
    switch (i) {
    case I_SYNC: {
        UNPACK(sync, sync);
        return m.cycle;
    }
    case I_FB_A: {
        UNPACK(joint_fb_a, joint_fb_a);
        s->q[0] = m.q_r_laa;
        s->q[1] = m.q_r_aaa;
        return m.cycle_tag;
    }
    case I_FB_B: {
        UNPACK(joint_fb_b, joint_fb_b);
        s->q[2] = m.q_r_saa;
        s->q[3] = m.q_l_laa;
        return m.cycle_tag;
    }
    case I_FB_C: {
        UNPACK(joint_fb_c, joint_fb_c);
        s->q[4] = m.q_l_aaa;
        s->q[5] = m.q_l_saa;
        return m.cycle_tag;
    }
    case I_GYRO: {
        UNPACK(imu_gyro, imu_gyro);
        s->gyro[0] = m.gyro_x;
        s->gyro[1] = m.gyro_y;
        s->gyro[2] = m.gyro_z;
        return m.cycle_tag;
    }
    case I_ACCEL: {
        UNPACK(imu_accel, imu_accel);
        s->accel[0] = m.accel_x;
        s->accel[1] = m.accel_y;
        s->accel[2] = m.accel_z;
        return m.cycle_tag;
    }
    case I_FSR_A: {
        UNPACK(foot_fsr_a, foot_fsr_a);
        s->fsr[0] = m.fsr_r_front_out;
        s->fsr[1] = m.fsr_r_front_in;
        return m.cycle_tag;
    }
    case I_FSR_B: {
        UNPACK(foot_fsr_b, foot_fsr_b);
        s->fsr[2] = m.fsr_r_rear_out;
        s->fsr[3] = m.fsr_r_rear_in;
        return m.cycle_tag;
    }
    case I_FSR_C: {
        UNPACK(foot_fsr_c, foot_fsr_c);
        s->fsr[4] = m.fsr_l_front_out;
        s->fsr[5] = m.fsr_l_front_in;
        return m.cycle_tag;
    }
    case I_FSR_D: {
        UNPACK(foot_fsr_d, foot_fsr_d);
        s->fsr[6] = m.fsr_l_rear_out;
        s->fsr[7] = m.fsr_l_rear_in;
        return m.cycle_tag;
    }
    case I_STATUS_A: {
        UNPACK(robot_status_a, robot_status_a);
        st->mode = m.mode;
        st->fell = m.fell;
        st->commands_clamped = m.commands_clamped;
        st->commands_rejected = m.commands_rejected;
        return m.cycle_tag;
    }
    case I_STATUS_B: {
        UNPACK(robot_status_b, robot_status_b);
        st->servo_hold = m.servo_hold;
        st->cmd_timeout = m.cmd_timeout;
        st->frames_rejected = m.frames_rejected;
        st->deadline_misses = m.deadline_misses;
        st->commands_late = 0; /* not carried by the classic profile */
        return m.cycle_tag;
    }
    default:
        return -1;
    }
}

static int classic_pack(int i, const struct tx_values *v, uint8_t *out)
{
    size_t n = classic_msgs[i].length;
    uint8_t tag = (uint8_t)(v->cycle % HOAP3_CLASSIC_JOINT_CMD_A_TAG_MODULUS);
    int r = -1;
    switch (i) {
    case I_CMD_A: {
        struct hoap3_classic_joint_cmd_a_t m;
        hoap3_classic_joint_cmd_a_init(&m);
        m.cycle_tag = tag;
        m.flags = v->flags;
        m.q_r_laa = v->q[0];
        m.q_r_aaa = v->q[1];
        r = hoap3_classic_joint_cmd_a_pack(out, &m, n);
        break;
    }
    case I_CMD_B: {
        struct hoap3_classic_joint_cmd_b_t m;
        hoap3_classic_joint_cmd_b_init(&m);
        m.cycle_tag = tag;
        m.q_r_saa = v->q[2];
        m.q_l_laa = v->q[3];
        r = hoap3_classic_joint_cmd_b_pack(out, &m, n);
        break;
    }
    case I_CMD_C: {
        struct hoap3_classic_joint_cmd_c_t m;
        hoap3_classic_joint_cmd_c_init(&m);
        m.cycle_tag = tag;
        m.q_l_aaa = v->q[4];
        m.q_l_saa = v->q[5];
        r = hoap3_classic_joint_cmd_c_pack(out, &m, n);
        break;
    }
    case I_HB: {
        struct hoap3_classic_ctrl_heartbeat_t m;
        hoap3_classic_ctrl_heartbeat_init(&m);
        m.cycle_tag = tag;
        m.state = v->state;
        m.flags = v->hb_flags;
        m.compute_time_us = v->compute_time_us;
        r = hoap3_classic_ctrl_heartbeat_pack(out, &m, n);
        break;
    }
    default:
        break;
    }
    return r == (int)n ? 0 : -1;
}

const struct profile PROFILE_CLASSIC = {
    HOAP3_CLASSIC_PROFILE, HOAP3_CLASSIC_CYCLE_US, 0, 6, classic_joint_names,
    HOAP3_CLASSIC_JOINT_FB_A_TAG_MODULUS, classic_msgs, N_MSGS,
    q_rad, q_counts, gyro_radps, accel_mps2, classic_unpack, classic_pack,
};

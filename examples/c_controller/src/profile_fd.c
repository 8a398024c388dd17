/*
 * Profile fd (CAN FD, 1 ms cycle, 21 joints): glue between the controller's arrays and the code
 * cantools generated from hoap3_fd.dbc. Only the order of the joints is written here (the DBC's
 * q_<NAME> signals, bus order); bit layouts, IDs, lengths, scales and periods are generated.
 */
#include "hoap3_fd.h"
#include "hoap3_fd_schedule.h"
#include "profile.h"

/* X(field of the generated structs, short name of the joint), bus order (Fujitsu ID 1..21). */
#define FD_JOINTS(X)                                                                          \
    X(q_r_lr, "R_LR") X(q_r_laa, "R_LAA") X(q_r_lfe, "R_LFE") X(q_r_kn, "R_KN")                 \
    X(q_r_afe, "R_AFE") X(q_r_aaa, "R_AAA") X(q_r_sfe, "R_SFE") X(q_r_saa, "R_SAA")             \
    X(q_r_shr, "R_SHR") X(q_r_eb, "R_EB") X(q_l_lr, "L_LR") X(q_l_laa, "L_LAA")                 \
    X(q_l_lfe, "L_LFE") X(q_l_kn, "L_KN") X(q_l_afe, "L_AFE") X(q_l_aaa, "L_AAA")               \
    X(q_l_sfe, "L_SFE") X(q_l_saa, "L_SAA") X(q_l_shr, "L_SHR") X(q_l_eb, "L_EB")               \
    X(q_chest, "CHEST")

#define NAME_OF(field, name) name,
static const char *const fd_joint_names[] = {FD_JOINTS(NAME_OF)};

#define MSG(NAME, FIELDS)                                                                     \
    {HOAP3_FD_##NAME##_FRAME_ID, HOAP3_FD_##NAME##_LENGTH, HOAP3_FD_##NAME##_SENDER,          \
     HOAP3_FD_##NAME##_GROUP, HOAP3_FD_##NAME##_PERIOD, HOAP3_FD_##NAME##_PHASE, FIELDS}

enum { I_SYNC, I_CMD, I_FB, I_GYRO, I_ACCEL, I_FSR, I_HB, I_STATUS, N_MSGS };

static const struct msg_def fd_msgs[N_MSGS] = {
    MSG(SYNC, 0),
    MSG(JOINT_CMD, 0),
    MSG(JOINT_FB, FIELD_Q),
    MSG(IMU_GYRO, FIELD_GYRO),
    MSG(IMU_ACCEL, FIELD_ACCEL),
    MSG(FOOT_FSR, FIELD_FSR),
    MSG(CTRL_HEARTBEAT, 0),
    MSG(ROBOT_STATUS, 0),
};

static double q_rad(int16_t c) { return hoap3_fd_joint_fb_q_r_lr_decode(c); }
static int16_t q_counts(double rad) { return hoap3_fd_joint_cmd_q_r_lr_encode(rad); }
static double gyro_radps(int16_t c) { return hoap3_fd_imu_gyro_gyro_x_decode(c); }
static double accel_mps2(int16_t c) { return hoap3_fd_imu_accel_accel_x_decode(c); }

static int64_t fd_unpack(int i, const uint8_t *d, struct sensors *s, struct robot_status *st)
{
    size_t n = fd_msgs[i].length;
    switch (i) {
    case I_SYNC: {
        struct hoap3_fd_sync_t m;
        if (hoap3_fd_sync_unpack(&m, d, n) != 0) return -1;
        return m.cycle;
    }
    case I_FB: {
        struct hoap3_fd_joint_fb_t m;
        int j = 0;
        if (hoap3_fd_joint_fb_unpack(&m, d, n) != 0) return -1;
#define GET_Q(field, name) s->q[j++] = m.field;
        FD_JOINTS(GET_Q)
#undef GET_Q
        return m.cycle;
    }
    case I_GYRO: {
        struct hoap3_fd_imu_gyro_t m;
        if (hoap3_fd_imu_gyro_unpack(&m, d, n) != 0) return -1;
        s->gyro[0] = m.gyro_x;
        s->gyro[1] = m.gyro_y;
        s->gyro[2] = m.gyro_z;
        return m.cycle;
    }
    case I_ACCEL: {
        struct hoap3_fd_imu_accel_t m;
        if (hoap3_fd_imu_accel_unpack(&m, d, n) != 0) return -1;
        s->accel[0] = m.accel_x;
        s->accel[1] = m.accel_y;
        s->accel[2] = m.accel_z;
        return m.cycle;
    }
    case I_FSR: {
        struct hoap3_fd_foot_fsr_t m;
        if (hoap3_fd_foot_fsr_unpack(&m, d, n) != 0) return -1;
        s->fsr[0] = m.fsr_r_front_out;
        s->fsr[1] = m.fsr_r_front_in;
        s->fsr[2] = m.fsr_r_rear_out;
        s->fsr[3] = m.fsr_r_rear_in;
        s->fsr[4] = m.fsr_l_front_out;
        s->fsr[5] = m.fsr_l_front_in;
        s->fsr[6] = m.fsr_l_rear_out;
        s->fsr[7] = m.fsr_l_rear_in;
        return m.cycle;
    }
    case I_STATUS: {
        struct hoap3_fd_robot_status_t m;
        if (hoap3_fd_robot_status_unpack(&m, d, n) != 0) return -1;
        st->mode = m.mode;
        st->servo_hold = m.servo_hold;
        st->cmd_timeout = m.cmd_timeout;
        st->fell = m.fell;
        st->commands_clamped = m.commands_clamped;
        st->commands_rejected = m.commands_rejected;
        st->frames_rejected = m.frames_rejected;
        st->deadline_misses = m.deadline_misses;
        st->commands_late = m.commands_late;
        return m.cycle;
    }
    default:
        return -1;
    }
}

static int fd_pack(int i, const struct tx_values *v, uint8_t *out)
{
    size_t n = fd_msgs[i].length;
    if (i == I_CMD) {
        struct hoap3_fd_joint_cmd_t m;
        int j = 0;
        hoap3_fd_joint_cmd_init(&m); /* CRC, CNT and the SecOC fields 0 (SecOC off) */
        m.cycle = v->cycle;
        m.flags = v->flags;
#define SET_Q(field, name) m.field = v->q[j++];
        FD_JOINTS(SET_Q)
#undef SET_Q
        return hoap3_fd_joint_cmd_pack(out, &m, n) == (int)n ? 0 : -1;
    }
    if (i == I_HB) {
        struct hoap3_fd_ctrl_heartbeat_t m;
        hoap3_fd_ctrl_heartbeat_init(&m);
        m.cycle = v->cycle;
        m.state = v->state;
        m.flags = v->hb_flags;
        m.compute_time_us = v->compute_time_us;
        return hoap3_fd_ctrl_heartbeat_pack(out, &m, n) == (int)n ? 0 : -1;
    }
    return -1;
}

const struct profile PROFILE_FD = {
    HOAP3_FD_PROFILE, HOAP3_FD_CYCLE_US, 1, 21, fd_joint_names, 0, fd_msgs, N_MSGS,
    q_rad, q_counts, gyro_radps, accel_mps2, fd_unpack, fd_pack,
};

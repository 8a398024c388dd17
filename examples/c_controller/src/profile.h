/*
 * A wire profile (one DBC) as the controller sees it: the message table and the glue between
 * the controller's arrays and the pack/unpack functions cantools generated from the DBC
 * (build/hoap3_<profile>.c). IDs, lengths and periods come from the generated macros, the
 * phases from build/hoap3_<profile>_schedule.h (the DBC's HilPhase attribute).
 * Portable C99.
 */
#ifndef HIL_PROFILE_H
#define HIL_PROFILE_H

#include <stddef.h>
#include <stdint.h>

#define PROFILE_MAX_JOINTS 21
#define PROFILE_MAX_MSGS 20
#define PROFILE_MAX_FRAME 64

enum msg_sender { SENDER_ROBOT = 0, SENDER_CONTROLLER = 1 };
enum msg_group { GROUP_SYNC, GROUP_SENSORS, GROUP_STATUS, GROUP_COMMAND, GROUP_HEARTBEAT };

/* Sensor fields a sensor frame carries (bit mask). */
#define FIELD_Q 1u
#define FIELD_GYRO 2u
#define FIELD_ACCEL 4u
#define FIELD_FSR 8u

struct msg_def {
    uint16_t id;
    uint8_t length;     /* bytes, exactly (FD frames padded to a valid FD length) */
    uint8_t sender;     /* enum msg_sender */
    uint8_t group;      /* enum msg_group */
    uint16_t period;    /* cycles: sent on cycles k with k % period == phase */
    uint16_t phase;
    uint8_t fields;     /* FIELD_* carried (sensor frames) */
};

/* One cycle's sensor values, raw counts as on the wire (bus joint order, IMU trunk axes). */
struct sensors {
    int16_t q[PROFILE_MAX_JOINTS];
    int16_t gyro[3];
    int16_t accel[3];
    uint16_t fsr[8];
    unsigned fields; /* FIELD_* present in this cycle */
};

/* The robot's status (ROBOT_STATUS), raw. */
struct robot_status {
    uint8_t mode, servo_hold, cmd_timeout, fell;
    uint16_t commands_clamped, commands_rejected, frames_rejected, deadline_misses, commands_late;
};

/* What the controller sends in one cycle, raw (before E2E). */
struct tx_values {
    uint32_t cycle;
    int16_t q[PROFILE_MAX_JOINTS]; /* joint targets, counts */
    uint8_t flags;                 /* JOINT_CMD flags (bit0 hold_request) */
    uint8_t state, hb_flags;       /* CTRL_HEARTBEAT */
    uint16_t compute_time_us;
};

struct profile {
    const char *name;       /* "fd" or "classic" */
    uint32_t cycle_us;      /* bus cycle (HilCycleTime_us) */
    int is_fd;              /* frames are CAN FD (FDF, BRS) */
    int n_joints;           /* bus joints */
    const char *const *joint_names; /* short names, bus order (q_<NAME> in the DBC) */
    uint32_t tag_modulus;   /* 0: frames carry the full 32-bit cycle; else cycle_tag modulus */
    const struct msg_def *msgs;
    int n_msgs;
    /* Scale of joint counts, rad per count; gyro rad/s per count; accel m/s^2 per count. */
    double (*q_rad)(int16_t counts);
    int16_t (*q_counts)(double rad);
    double (*gyro_radps)(int16_t counts);
    double (*accel_mps2)(int16_t counts);
    /*
     * Unpack a ROBOT frame (msgs[i]) that passed the E2E checks. Returns its cycle (SYNC,
     * fd) or cycle tag (classic, non-SYNC). Sensor frames write their fields into *s, status
     * frames into *st. Returns -1 if the generated unpack refused it.
     */
    int64_t (*unpack)(int i, const uint8_t *data, struct sensors *s, struct robot_status *st);
    /* Pack CONTROLLER frame msgs[i] from *v with counter and CRC zero (E2E is applied after). */
    int (*pack)(int i, const struct tx_values *v, uint8_t *out);
};

extern const struct profile PROFILE_FD;
extern const struct profile PROFILE_CLASSIC;

/* Index of the message with frame ID `id` in p->msgs, or -1. */
int profile_find(const struct profile *p, uint32_t id);
/* Index of joint `short_name` (e.g. "R_AFE") on the bus, or -1. */
int profile_joint(const struct profile *p, const char *short_name);
/* 1 if msgs[i] is due in cycle k. */
int profile_due(const struct profile *p, int i, uint32_t k);

#endif

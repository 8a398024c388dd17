/*
 * The controller as a CAN node, without the bus: feed it every received frame, it calls back
 * `send` with the frames to transmit. What it does (docs/protocol.md):
 *   - checks each frame: ID known (standard, data), not one of its own IDs, DBC length, E2E CRC
 *     and counter; a frame failing a check is counted by reason and not used;
 *   - on SYNC(k) notes k; assembles the sensor frames of k (joints, gyro, accelerometer, FSRs:
 *     what the profile schedules in k), full cycle numbers from the cycle tags (classic);
 *   - when the packet of k is complete, runs the law and sends JOINT_CMD(cycle = k) and the
 *     heartbeat (when due), before SYNC(k+1): a SYNC whose answer was not sent by the next SYNC
 *     is counted late;
 *   - a robot that restarts (SYNC far behind) starts the law over.
 * Portable C99: the operating system is behind `send` and `now_ns`.
 */
#ifndef HIL_CONTROLLER_H
#define HIL_CONTROLLER_H

#include <stdint.h>

#include "e2e.h"
#include "law.h"
#include "profile.h"

struct ctl_counts {
    uint64_t syncs;            /* SYNC frames accepted */
    uint64_t cycles;           /* commands sent (SYNCs answered) */
    uint64_t late;             /* SYNC(k) not answered before SYNC(k+1) */
    uint64_t received;         /* frames accepted (length, CRC, counter good) */
    uint64_t lost;             /* frames missing by the E2E counters */
    uint64_t unknown_id;       /* ID not in the DBC, extended ID, remote frame */
    uint64_t bad_length;       /* length differs from the DBC */
    uint64_t corrupted;        /* CRC wrong */
    uint64_t repeated;         /* counter equal to the last accepted */
    uint64_t reordered;        /* counter behind the last accepted (stale) */
    uint64_t own_echo_ignored; /* a CONTROLLER frame (another controller, or our own echo) */
    uint64_t stale;            /* valid frames of an older cycle than the one assembled */
    uint64_t incomplete;       /* packets dropped: a newer cycle started first */
    uint64_t robot_restarts;   /* SYNC went back more than 64 cycles: law started over */
    uint64_t send_errors;      /* frames the bus refused */
    uint32_t compute_us_max;   /* last packet frame in -> command out, longest */
};

struct assembly {
    int active, done;
    uint32_t cycle;
    uint32_t parts; /* bit i: msgs[i] of this cycle is in data[i] */
    uint8_t data[PROFILE_MAX_MSGS][PROFILE_MAX_FRAME];
};

struct ctl {
    const struct profile *p;
    struct law law;
    struct e2e_rx rx[PROFILE_MAX_MSGS];
    uint8_t tx_cnt[PROFILE_MAX_MSGS];
    int have_sync;
    uint32_t sync_cycle;
    int have_answer;
    uint32_t answered_cycle;
    int have_packet;
    uint32_t packet_cycle; /* last packet the law ran on */
    struct assembly sens, stat;
    struct sensors s;           /* last complete sensor packet */
    struct robot_status status; /* last complete robot status */
    int have_status;
    int16_t q_cmd[PROFILE_MAX_JOINTS];
    int law_state;
    struct ctl_counts n;
    int bus_error; /* first error `send` returned (negative errno), 0 if none */
    /* Transmit one frame; return 0, or a negative error code. */
    int (*send)(void *ctx, uint32_t id, const uint8_t *data, uint8_t len, int fd);
    void *send_ctx;
    /* A monotonic clock, ns (for the compute time in the heartbeat). */
    uint64_t (*now_ns)(void);
};

void ctl_init(struct ctl *c, const struct profile *p, const struct law_gains *g,
              int (*send)(void *, uint32_t, const uint8_t *, uint8_t, int), void *send_ctx,
              uint64_t (*now_ns)(void));

/* What a frame was. */
enum ctl_frame {
    CTL_REJECTED = 0, /* failed a check (counted) */
    CTL_ROBOT = 1,    /* a valid ROBOT frame (the robot is alive) */
    CTL_IGNORED = 2   /* own ID (counted) */
};

/*
 * One received frame: 11- or 29-bit `id` (is_ext), remote flag, payload. `t_rx_ns` is when it
 * was read (now_ns clock). Returns enum ctl_frame.
 */
int ctl_on_frame(struct ctl *c, uint32_t id, int is_ext, int is_rtr, const uint8_t *data,
                 uint8_t len, uint64_t t_rx_ns);

/* Frames rejected as bad (the contract's `frames_rejected`: unknown ID, length, CRC, counter). */
uint64_t ctl_rejected(const struct ctl *c);

#endif

/* The controller node's protocol logic, bus-independent; see controller.h. */
#include <string.h>

#include "controller.h"

#define RESTART_CYCLES 64u /* a cycle this far behind: the robot restarted its count */
#define TAG_AHEAD 7        /* cycle tags unwrap into [ref - (modulus - 8), ref + 7] */

void ctl_init(struct ctl *c, const struct profile *p, const struct law_gains *g,
              int (*send)(void *, uint32_t, const uint8_t *, uint8_t, int), void *send_ctx,
              uint64_t (*now_ns)(void))
{
    int i;
    memset(c, 0, sizeof(*c));
    c->p = p;
    law_init(&c->law, p, g);
    for (i = 0; i < PROFILE_MAX_MSGS; i++) {
        e2e_rx_reset(&c->rx[i]);
    }
    c->send = send;
    c->send_ctx = send_ctx;
    c->now_ns = now_ns;
}

uint64_t ctl_rejected(const struct ctl *c)
{
    return c->n.unknown_id + c->n.bad_length + c->n.corrupted + c->n.repeated + c->n.reordered;
}

/* Full cycle number whose value modulo `modulus` is `tag`, in [ref - (modulus - 8), ref + 7]. */
static uint32_t unwrap_tag(uint32_t tag, uint32_t modulus, uint32_t ref)
{
    int64_t base = (int64_t)ref - (int64_t)(modulus - 1 - TAG_AHEAD);
    int64_t m = (int64_t)modulus;
    int64_t c = base + ((((int64_t)tag - base) % m) + m) % m;
    return (uint32_t)(c < 0 ? c + m : c);
}

/* Signed distance a - b of two cycle numbers (modulo 2^32). */
static int64_t cycle_diff(uint32_t a, uint32_t b)
{
    return (int64_t)(int32_t)(a - b);
}

/* Due messages of `group` in cycle k, as a bit mask over msgs[]. */
static uint32_t due_mask(const struct profile *p, int group, uint32_t k, int scheduled)
{
    uint32_t m = 0;
    int i;
    for (i = 0; i < p->n_msgs; i++) {
        if (p->msgs[i].group == group && (!scheduled || profile_due(p, i, k))) {
            m |= 1u << i;
        }
    }
    return m;
}

/* canlink's assembler: 1 when the due set of `cycle` is complete (then a->data holds it). */
static int asm_add(struct ctl *c, struct assembly *a, uint32_t cycle, int i, const uint8_t *data,
                   uint32_t due)
{
    if (!a->active || cycle_diff(cycle, a->cycle) > 0 ||
        cycle_diff(cycle, a->cycle) < -(int64_t)RESTART_CYCLES) {
        if (a->parts && !a->done) {
            c->n.incomplete++;
        }
        a->active = 1;
        a->cycle = cycle;
        a->parts = 0;
        a->done = 0;
    } else if (cycle_diff(cycle, a->cycle) < 0) {
        c->n.stale++;
        return 0;
    }
    if (a->done) { /* a second complete set of the same cycle starts over */
        a->parts = 0;
        a->done = 0;
    }
    memcpy(a->data[i], data, c->p->msgs[i].length);
    a->parts |= 1u << i;
    if ((due & ~a->parts) == 0) {
        a->done = 1;
        return 1;
    }
    return 0;
}

static void send_answer(struct ctl *c, uint32_t k, uint64_t t_rx_ns)
{
    const struct profile *p = c->p;
    struct tx_values v;
    uint8_t buf[PROFILE_MAX_FRAME];
    int i, j;
    uint64_t dt_ns = c->now_ns ? c->now_ns() - t_rx_ns : 0;
    uint32_t us = (uint32_t)(dt_ns / 1000u);
    memset(&v, 0, sizeof(v));
    v.cycle = k;
    for (j = 0; j < p->n_joints; j++) {
        v.q[j] = c->q_cmd[j];
    }
    v.flags = 0;
    v.state = (uint8_t)c->law_state; /* CTRL_HEARTBEAT state: 0 STARTING, 1 RUNNING */
    v.hb_flags = (uint8_t)((us > p->cycle_us) ? 2u : 0u); /* bit1 overrun */
    v.compute_time_us = (uint16_t)(us > 65535u ? 65535u : us);
    if (us > c->n.compute_us_max) {
        c->n.compute_us_max = us;
    }
    for (i = 0; i < p->n_msgs; i++) {
        const struct msg_def *m = &p->msgs[i];
        int r;
        if (m->sender != SENDER_CONTROLLER || !profile_due(p, i, k)) {
            continue;
        }
        if (m->group != GROUP_COMMAND && m->group != GROUP_HEARTBEAT) {
            continue;
        }
        memset(buf, 0, sizeof(buf));
        if (p->pack(i, &v, buf) != 0) {
            c->n.send_errors++;
            continue;
        }
        e2e_protect(buf, m->length, m->id, c->tx_cnt[i]);
        c->tx_cnt[i] = (uint8_t)(c->tx_cnt[i] + 1u);
        r = c->send(c->send_ctx, m->id, buf, m->length, p->is_fd);
        if (r != 0) {
            c->n.send_errors++;
            if (!c->bus_error) {
                c->bus_error = r;
            }
        }
    }
    c->have_answer = 1;
    c->answered_cycle = k;
    c->n.cycles++;
}

static void on_sync(struct ctl *c, uint32_t k)
{
    if (c->have_sync && k != c->sync_cycle) {
        if (!(c->have_answer && c->answered_cycle == c->sync_cycle)) {
            c->n.late++;
        }
        if (cycle_diff(k, c->sync_cycle) < -(int64_t)RESTART_CYCLES) {
            c->n.robot_restarts++; /* a new run of the robot: hold its posture, new reference */
            law_reset(&c->law);
            c->have_packet = 0;
            c->have_answer = 0;
        }
    }
    c->have_sync = 1;
    c->sync_cycle = k;
    c->n.syncs++;
}

static void on_packet(struct ctl *c, uint32_t k, uint64_t t_rx_ns)
{
    const struct profile *p = c->p;
    struct robot_status scratch;
    int i;
    if (c->have_packet && cycle_diff(k, c->packet_cycle) <= 0) {
        return; /* the same cycle again (or older): the law has run on it */
    }
    memset(&c->s, 0, sizeof(c->s));
    for (i = 0; i < p->n_msgs; i++) {
        if (c->sens.parts & (1u << i)) {
            p->unpack(i, c->sens.data[i], &c->s, &scratch);
            c->s.fields |= p->msgs[i].fields;
        }
    }
    c->law_state = law_step(&c->law, k, &c->s, c->q_cmd);
    c->have_packet = 1;
    c->packet_cycle = k;
    /* the answer to SYNC(k) is due before SYNC(k+1): not once that has come */
    if (!c->have_sync || cycle_diff(k, c->sync_cycle) >= 0) {
        if (!(c->have_answer && c->answered_cycle == k)) {
            send_answer(c, k, t_rx_ns);
        }
    }
}

static void on_status(struct ctl *c)
{
    const struct profile *p = c->p;
    struct sensors scratch;
    int i;
    for (i = 0; i < p->n_msgs; i++) {
        if (c->stat.parts & (1u << i)) {
            p->unpack(i, c->stat.data[i], &scratch, &c->status);
        }
    }
    c->have_status = 1;
}

int ctl_on_frame(struct ctl *c, uint32_t id, int is_ext, int is_rtr, const uint8_t *data,
                 uint8_t len, uint64_t t_rx_ns)
{
    const struct profile *p = c->p;
    const struct msg_def *m;
    struct sensors scratch_s;
    struct robot_status scratch_st;
    int64_t raw;
    uint32_t k;
    int i = is_ext || is_rtr ? -1 : profile_find(p, id);
    if (i < 0) {
        c->n.unknown_id++;
        return CTL_REJECTED;
    }
    m = &p->msgs[i];
    if (m->sender == SENDER_CONTROLLER) {
        c->n.own_echo_ignored++;
        return CTL_IGNORED;
    }
    switch (e2e_rx_check(&c->rx[i], data, len, m->length, m->id)) {
    case E2E_OK:
        break;
    case E2E_BAD_LENGTH:
        c->n.bad_length++;
        return CTL_REJECTED;
    case E2E_CORRUPTED:
        c->n.corrupted++;
        return CTL_REJECTED;
    case E2E_REPEATED:
        c->n.repeated++;
        return CTL_REJECTED;
    case E2E_REORDERED:
        c->n.reordered++;
        return CTL_REJECTED;
    }
    c->n.received++;
    c->n.lost += c->rx[i].lost_last;
    raw = p->unpack(i, data, &scratch_s, &scratch_st);
    if (raw < 0) {
        return CTL_ROBOT; /* cannot happen with a length-checked frame */
    }
    if (m->group == GROUP_SYNC) {
        on_sync(c, (uint32_t)raw);
        return CTL_ROBOT;
    }
    if (!c->have_sync) {
        return CTL_ROBOT; /* the cycle of a frame is known from the first SYNC on */
    }
    k = p->tag_modulus ? unwrap_tag((uint32_t)raw, p->tag_modulus, c->sync_cycle) : (uint32_t)raw;
    if (m->group == GROUP_SENSORS) {
        if (asm_add(c, &c->sens, k, i, data, due_mask(p, GROUP_SENSORS, k, 1))) {
            on_packet(c, k, t_rx_ns);
        }
    } else if (m->group == GROUP_STATUS) {
        if (asm_add(c, &c->stat, k, i, data, due_mask(p, GROUP_STATUS, k, 0))) {
            on_status(c);
        }
    }
    return CTL_ROBOT;
}

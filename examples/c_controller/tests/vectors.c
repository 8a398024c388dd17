/*
 * Test driver: the E2E code and the profile glue against vectors from the Python codec
 * (tests/test_c_controller.py writes them from canlink and compares the answers). One command
 * per stdin line, one answer line on stdout:
 *   crc ID HEX                    -> CRC (4 hex digits) of payload HEX with data ID
 *   rx SLOT ID LEN HEX            -> verdict and frames lost ("ok 0", "corrupted 0", ...),
 *                                    receive state SLOT (0..63), DBC length LEN
 *   tx SLOT ID HEX                -> HEX with counter (per SLOT, from 0) and CRC applied
 *   unpack PROFILE ID HEX         -> "RAW | q... | gyro | accel | fsr | status" of a ROBOT frame
 *   pack PROFILE CYCLE FLAGS STATE HBFLAGS US Q...  -> "ID:HEX ..." CONTROLLER frames of CYCLE,
 *                                    counters per profile and message, from 0
 * IDs and numbers in decimal or 0x hex.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "e2e.h"
#include "profile.h"

#define SLOTS 64

static int hex_decode(const char *h, uint8_t *out, size_t max)
{
    size_t n = strlen(h), i;
    if (n % 2 || n / 2 > max) {
        return -1;
    }
    for (i = 0; i < n / 2; i++) {
        unsigned v;
        if (sscanf(h + 2 * i, "%2x", &v) != 1) {
            return -1;
        }
        out[i] = (uint8_t)v;
    }
    return (int)(n / 2);
}

static void hex_print(const uint8_t *d, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        printf("%02X", d[i]);
    }
}

static const struct profile *profile_named(const char *name)
{
    if (strcmp(name, "fd") == 0) return &PROFILE_FD;
    if (strcmp(name, "classic") == 0) return &PROFILE_CLASSIC;
    return NULL;
}

int main(void)
{
    static struct e2e_rx rx[SLOTS];
    static uint8_t tx_cnt[SLOTS];
    static uint8_t pack_cnt[2][PROFILE_MAX_MSGS];
    char line[4096];
    int i;
    for (i = 0; i < SLOTS; i++) {
        e2e_rx_reset(&rx[i]);
    }
    while (fgets(line, sizeof(line), stdin)) {
        char *tok[64];
        int n = 0;
        char *t = strtok(line, " \t\r\n");
        uint8_t buf[2 * PROFILE_MAX_FRAME]; /* room for over-long test frames */
        while (t && n < 64) {
            tok[n++] = t;
            t = strtok(NULL, " \t\r\n");
        }
        if (n == 0) {
            continue;
        }
        if (strcmp(tok[0], "crc") == 0 && n == 3) {
            int len = hex_decode(tok[2], buf, sizeof(buf));
            if (len < 3) goto bad;
            printf("%04x\n", e2e_crc(buf, (size_t)len, (uint16_t)strtoul(tok[1], NULL, 0)));
        } else if (strcmp(tok[0], "rx") == 0 && n == 5) {
            int slot = atoi(tok[1]), len = hex_decode(tok[4], buf, sizeof(buf));
            enum e2e_verdict v;
            if (slot < 0 || slot >= SLOTS || len < 0) goto bad;
            v = e2e_rx_check(&rx[slot], buf, (size_t)len, strtoul(tok[3], NULL, 0),
                             (uint16_t)strtoul(tok[2], NULL, 0));
            printf("%s %u\n", e2e_verdict_name(v), rx[slot].lost_last);
        } else if (strcmp(tok[0], "tx") == 0 && n == 4) {
            int slot = atoi(tok[1]), len = hex_decode(tok[3], buf, sizeof(buf));
            if (slot < 0 || slot >= SLOTS || len < 3) goto bad;
            e2e_protect(buf, (size_t)len, (uint16_t)strtoul(tok[2], NULL, 0), tx_cnt[slot]++);
            hex_print(buf, (size_t)len);
            printf("\n");
        } else if (strcmp(tok[0], "unpack") == 0 && n == 4) {
            const struct profile *p = profile_named(tok[1]);
            int k, len = hex_decode(tok[3], buf, sizeof(buf));
            struct sensors s;
            struct robot_status st;
            long long raw;
            if (p == NULL || len < 0) goto bad;
            k = profile_find(p, strtoul(tok[2], NULL, 0));
            if (k < 0 || len != p->msgs[k].length) goto bad;
            memset(&s, 0, sizeof(s));
            memset(&st, 0, sizeof(st));
            raw = (long long)p->unpack(k, buf, &s, &st);
            printf("%lld |", raw);
            for (i = 0; i < p->n_joints; i++) printf(" %d", s.q[i]);
            printf(" | %d %d %d | %d %d %d |", s.gyro[0], s.gyro[1], s.gyro[2], s.accel[0],
                   s.accel[1], s.accel[2]);
            for (i = 0; i < 8; i++) printf(" %u", s.fsr[i]);
            printf(" | %u %u %u %u %u %u %u %u %u\n", st.mode, st.servo_hold, st.cmd_timeout,
                   st.fell, st.commands_clamped, st.commands_rejected, st.frames_rejected,
                   st.deadline_misses, st.commands_late);
        } else if (strcmp(tok[0], "pack") == 0 && n >= 7) {
            const struct profile *p = profile_named(tok[1]);
            struct tx_values v;
            int pi = p == &PROFILE_FD ? 0 : 1, first = 1;
            if (p == NULL || n != 7 + p->n_joints) goto bad;
            memset(&v, 0, sizeof(v));
            v.cycle = (uint32_t)strtoul(tok[2], NULL, 0);
            v.flags = (uint8_t)atoi(tok[3]);
            v.state = (uint8_t)atoi(tok[4]);
            v.hb_flags = (uint8_t)atoi(tok[5]);
            v.compute_time_us = (uint16_t)atoi(tok[6]);
            for (i = 0; i < p->n_joints; i++) v.q[i] = (int16_t)atoi(tok[7 + i]);
            for (i = 0; i < p->n_msgs; i++) {
                const struct msg_def *m = &p->msgs[i];
                if (m->sender != SENDER_CONTROLLER || !profile_due(p, i, v.cycle)) continue;
                memset(buf, 0, sizeof(buf));
                if (p->pack(i, &v, buf) != 0) goto bad;
                e2e_protect(buf, m->length, m->id, pack_cnt[pi][i]++);
                printf(first ? "%X:" : " %X:", m->id);
                hex_print(buf, m->length);
                first = 0;
            }
            printf("\n");
        } else {
            goto bad;
        }
        fflush(stdout);
        continue;
    bad:
        printf("error\n");
        fflush(stdout);
    }
    return 0;
}

/*
 * Test driver: the controller (controller.c, law.c, the generated code) without a socket.
 * Reads frames in candump -L format on stdin ("(T) IFACE ID#HEX" classic, "ID##FHEX" FD) and
 * writes the frames it sends, in the same format, on stdout; then one line "#json {...}" with
 * its counters. With --trace, one line per law step:
 * "#law CYCLE PITCH ROLL U_PITCH U_ROLL SLOPE_PITCH SLOPE_ROLL" (rad, %.17g).
 * The clock is the input's timestamps, so the run is deterministic. Options as hoap3_ctl:
 * --profile, --no-feedback, --kp-pitch, --kp-roll, --tau, --slope-tau.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "controller.h"
#include "report.h"

static uint64_t g_now_ns;
static double g_now_s;

static uint64_t now_ns(void) { return g_now_ns; }

static int send_frame(void *ctx, uint32_t id, const uint8_t *data, uint8_t len, int fd)
{
    uint8_t i;
    (void)ctx;
    printf("(%.6f) replay %03X#%s", g_now_s, id, fd ? "#1" : "");
    for (i = 0; i < len; i++) printf("%02X", data[i]);
    printf("\n");
    return 0;
}

int main(int argc, char **argv)
{
    const struct profile *p = &PROFILE_FD;
    struct law_gains g;
    struct ctl c;
    char line[512];
    int i, trace = 0, feedback = 1;
    uint32_t last_packet = 0;
    int had_packet = 0;
    law_default_gains(&g);
    for (i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : "";
        double *dst = NULL;
        if (strcmp(a, "--trace") == 0) { trace = 1; continue; }
        if (strcmp(a, "--no-feedback") == 0) { feedback = 0; continue; }
        if (strcmp(a, "--profile") == 0) {
            p = strcmp(v, "classic") == 0 ? &PROFILE_CLASSIC : &PROFILE_FD;
            i++;
            continue;
        }
        if (strcmp(a, "--kp-pitch") == 0) dst = &g.kp_pitch;
        else if (strcmp(a, "--kp-roll") == 0) dst = &g.kp_roll;
        else if (strcmp(a, "--tau") == 0) dst = &g.tau_s;
        else if (strcmp(a, "--slope-tau") == 0) dst = &g.slope_tau_s;
        if (dst == NULL) {
            fprintf(stderr, "ctl_replay: unknown option %s\n", a);
            return 2;
        }
        *dst = atof(v);
        i++;
    }
    if (!feedback) g.kp_pitch = g.kp_roll = 0.0;
    ctl_init(&c, p, &g, send_frame, NULL, now_ns);
    while (fgets(line, sizeof(line), stdin)) {
        double t;
        char iface[32], frame[300];
        char *hash, *hex;
        uint8_t data[64];
        unsigned id;
        int len = 0, fd = 0, ext;
        if (sscanf(line, "(%lf) %31s %299s", &t, iface, frame) != 3) continue;
        hash = strchr(frame, '#');
        if (hash == NULL) continue;
        *hash = '\0';
        ext = strlen(frame) > 3;
        id = (unsigned)strtoul(frame, NULL, 16);
        hex = hash + 1;
        if (*hex == '#') { fd = 1; hex += 2; }
        if (*hex == 'R') continue; /* remote frame */
        while (hex[0] && hex[1] && len < 64) {
            unsigned v;
            if (sscanf(hex, "%2x", &v) != 1) break;
            data[len++] = (uint8_t)v;
            hex += 2;
        }
        (void)fd;
        g_now_s = t;
        g_now_ns = (uint64_t)(t * 1e9);
        ctl_on_frame(&c, id, ext, 0, data, (uint8_t)len, g_now_ns);
        if (trace && c.have_packet && (!had_packet || c.packet_cycle != last_packet)) {
            printf("#law %lu %.17g %.17g %.17g %.17g %.17g %.17g\n",
                   (unsigned long)c.packet_cycle, c.law.pitch_rad, c.law.roll_rad,
                   c.law.u_pitch_rad, c.law.u_roll_rad, c.law.slope_pitch_rad,
                   c.law.slope_roll_rad);
            had_packet = 1;
            last_packet = c.packet_cycle;
        }
    }
    printf("#json ");
    report_json(stdout, &c, "replay", feedback, "end of input", NULL);
    return 0;
}

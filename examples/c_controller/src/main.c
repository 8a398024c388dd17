/*
 * hoap3_ctl: a balance controller for the emulated HOAP-3, in C on Linux SocketCAN.
 * Argument parsing, the receive loop, signals and the JSON line at exit; the protocol is in
 * controller.c, the law in law.c, the socket and the clock in canio_linux.c.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "canio.h"
#include "controller.h"
#include "report.h"

static const char USAGE[] =
    "usage: hoap3_ctl --bus IFACE [--profile fd|classic] [--no-feedback] [--kp-pitch X]\n"
    "                 [--kp-roll X] [--tau S] [--slope-tau S] [--idle-timeout S]\n"
    "                 [--connect-timeout S] [--max-cycles N] [--quiet]\n";

static const char HELP[] =
    "\n"
    "A balance controller for the emulated HOAP-3 on a SocketCAN bus (docs/protocol.md): on\n"
    "each SYNC(k) it reads the joints, gyro, accelerometer and FSRs of cycle k, checks length,\n"
    "E2E CRC and counter of every frame (bad frames are counted and never used), and answers\n"
    "JOINT_CMD(cycle = k) before SYNC(k+1): posture hold plus ankle pitch and roll feedback\n"
    "against the slope under the feet, from the trunk attitude (complementary filter of gyro\n"
    "and accelerometer) and the encoders. At exit it prints one JSON line of counters on\n"
    "stdout (cycles, late, rejected by reason, ...).\n"
    "\n"
    "options:\n"
    "  --bus IFACE           SocketCAN interface: vcan0, can0, or socketcan:vcan0 (required)\n"
    "  --profile P           wire profile: fd (CAN FD, 1 ms, default) or classic (8-byte\n"
    "                        frames, 2 ms, the 6 roll joints)\n"
    "  --no-feedback         feedback gains 0: posture hold alone\n"
    "  --kp-pitch X          ankle pitch per ramp pitch, rad/rad (default 1: the trunk keeps\n"
    "                        its attitude)\n"
    "  --kp-roll X           leg lean (ankle and hip roll) per ramp roll, rad/rad (default 1)\n"
    "  --tau S               complementary filter time constant, s (default 0.5)\n"
    "  --slope-tau S         low-pass of the slope estimate, s (default 0.3)\n"
    "  --idle-timeout S      exit 0 when the robot has been quiet this long, s (default 2)\n"
    "  --connect-timeout S   exit 1 if no robot frame came within S s (default 0: wait)\n"
    "  --max-cycles N        exit 0 after answering N cycles (default 0: no limit)\n"
    "  --quiet               no start-up line on stderr\n"
    "  -h, --help            this help\n"
    "\n"
    "examples:\n"
    "  hoap3_ctl --bus vcan0 &  hil emulate --bus socketcan:vcan0 --lockstep\n"
    "  hoap3_ctl --bus socketcan:vcan0 --no-feedback       # posture hold alone\n"
    "  hoap3_ctl --bus vcan0 --profile classic &  hil emulate --bus socketcan:vcan0 "
    "--profile classic\n"
    "\n"
    "Start it before the robot (it waits for SYNC); a restarted controller rejoins a running\n"
    "robot at its next SYNC. Exit status: 0 clean end (robot quiet, SIGINT/SIGTERM,\n"
    "--max-cycles), 1 the bus failed or no robot within --connect-timeout, 2 bad arguments or\n"
    "the bus cannot be opened (one line on stderr).\n";

static volatile sig_atomic_t g_stop = 0;
static volatile sig_atomic_t g_signal = 0;

static void on_signal(int sig)
{
    g_stop = 1;
    g_signal = sig;
}

static int send_frame(void *ctx, uint32_t id, const uint8_t *data, uint8_t len, int fd)
{
    return canio_send(*(int *)ctx, id, data, len, fd);
}

static int bad_arg(const char *opt, const char *value, const char *accepted)
{
    fprintf(stderr, "hoap3_ctl: %s %s: accepted %s\n", opt, value ? value : "(missing)",
            accepted);
    return 2;
}

/* A finite number in [lo, hi] from text, or -1. */
static int parse_num(const char *s, double lo, double hi, double *out)
{
    char *end;
    double v;
    if (s == NULL || *s == '\0') {
        return -1;
    }
    errno = 0;
    v = strtod(s, &end);
    if (errno != 0 || *end != '\0' || !(v >= lo && v <= hi)) {
        return -1;
    }
    *out = v;
    return 0;
}

int main(int argc, char **argv)
{
    const struct profile *p = &PROFILE_FD;
    struct law_gains g;
    struct ctl c;
    struct canio_frame f;
    struct sigaction sa;
    char err[256];
    const char *bus = NULL;
    const char *end = "robot quiet";
    const char *bus_error = NULL;
    char bus_error_buf[128];
    double idle_s = 2.0, connect_s = 0.0, max_cycles = 0.0;
    int feedback = 1, quiet = 0, h, i, seen_robot = 0, rc = 0;
    uint64_t t_start, t_last_robot;
    law_default_gains(&g);
    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        double x;
        if (strcmp(a, "-h") == 0 || strcmp(a, "--help") == 0) {
            fputs(USAGE, stdout);
            fputs(HELP, stdout);
            return 0;
        } else if (strcmp(a, "--no-feedback") == 0) {
            feedback = 0;
        } else if (strcmp(a, "--quiet") == 0) {
            quiet = 1;
        } else if (strcmp(a, "--bus") == 0) {
            if (v == NULL || *v == '\0') {
                return bad_arg(a, v, "a SocketCAN interface, e.g. vcan0 or socketcan:vcan0");
            }
            bus = v;
            i++;
        } else if (strcmp(a, "--profile") == 0) {
            if (v != NULL && strcmp(v, "fd") == 0) {
                p = &PROFILE_FD;
            } else if (v != NULL && strcmp(v, "classic") == 0) {
                p = &PROFILE_CLASSIC;
            } else {
                return bad_arg(a, v, "fd or classic");
            }
            i++;
        } else {
            double *dst = NULL, lo = 0.0, hi = 10.0;
            const char *what = "a number from 0 to 10";
            if (strcmp(a, "--kp-pitch") == 0) {
                dst = &g.kp_pitch;
            } else if (strcmp(a, "--kp-roll") == 0) {
                dst = &g.kp_roll;
            } else if (strcmp(a, "--tau") == 0) {
                dst = &g.tau_s, lo = 0.001, hi = 100.0, what = "0.001 to 100 (s)";
            } else if (strcmp(a, "--slope-tau") == 0) {
                dst = &g.slope_tau_s, lo = 0.001, hi = 100.0, what = "0.001 to 100 (s)";
            } else if (strcmp(a, "--idle-timeout") == 0) {
                dst = &idle_s, lo = 0.01, hi = 3600.0, what = "0.01 to 3600 (s)";
            } else if (strcmp(a, "--connect-timeout") == 0) {
                dst = &connect_s, hi = 86400.0, what = "0 (wait) to 86400 (s)";
            } else if (strcmp(a, "--max-cycles") == 0) {
                dst = &max_cycles, hi = 4294967295.0, what = "a whole number 0 to 4294967295";
            } else {
                fprintf(stderr, "hoap3_ctl: unknown option %s (see --help)\n%s", a, USAGE);
                return 2;
            }
            if (parse_num(v, lo, hi, &x) != 0 ||
                (dst == &max_cycles && x != (double)(unsigned long)x)) {
                return bad_arg(a, v, what);
            }
            *dst = x;
            i++;
        }
    }
    if (bus == NULL) {
        fprintf(stderr, "hoap3_ctl: --bus is required (e.g. --bus vcan0)\n%s", USAGE);
        return 2;
    }
    if (strncmp(bus, "socketcan:", 10) == 0) {
        bus += 10;
    } else if (strchr(bus, ':') != NULL) {
        return bad_arg("--bus", bus, "a SocketCAN interface, e.g. vcan0 or socketcan:vcan0 "
                                     "(this controller speaks SocketCAN only)");
    }
    if (!feedback) {
        g.kp_pitch = g.kp_roll = 0.0;
    }
    h = canio_open(bus, p->is_fd, err, sizeof(err));
    if (h < 0) {
        fprintf(stderr, "hoap3_ctl: %s\n", err);
        return 2;
    }
    memset(&sa, 0, sizeof(sa));
    sa.sa_handler = on_signal; /* no SA_RESTART: a signal ends the wait in canio_recv */
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    ctl_init(&c, p, &g, send_frame, &h, canio_now_ns);
    if (!quiet) {
        fprintf(stderr, "hoap3_ctl: listening on %s (profile %s, %s), waiting for SYNC\n", bus,
                p->name, feedback ? "posture hold + ankle feedback" : "posture hold alone");
    }
    t_start = t_last_robot = canio_now_ns();
    while (!g_stop) {
        uint64_t now = canio_now_ns();
        int timeout_ms = 100, r;
        if (seen_robot) {
            double left = idle_s - (double)(now - t_last_robot) * 1e-9;
            if (left <= 0.0) {
                end = "robot quiet";
                break;
            }
            timeout_ms = (int)(left * 1000.0) + 1;
        } else if (connect_s > 0.0) {
            double left = connect_s - (double)(now - t_start) * 1e-9;
            if (left <= 0.0) {
                end = "no robot";
                rc = 1;
                break;
            }
            timeout_ms = (int)(left * 1000.0) + 1;
        }
        if (timeout_ms > 100) {
            timeout_ms = 100;
        }
        r = canio_recv(h, &f, timeout_ms);
        if (r == -EINTR || r == 0) {
            continue;
        }
        if (r < 0) {
            snprintf(bus_error_buf, sizeof(bus_error_buf), "receive failed: %s", strerror(-r));
            bus_error = bus_error_buf;
            break;
        }
        if (ctl_on_frame(&c, f.id, f.is_ext, f.is_rtr, f.data, f.len, canio_now_ns()) ==
            CTL_ROBOT) {
            seen_robot = 1;
            t_last_robot = canio_now_ns();
        }
        if (c.bus_error != 0) {
            if (c.bus_error != -ENOBUFS && c.bus_error != -EAGAIN) {
                snprintf(bus_error_buf, sizeof(bus_error_buf), "send failed: %s",
                         strerror(-c.bus_error));
                bus_error = bus_error_buf;
                break;
            }
            c.bus_error = 0; /* transmit queue full: that frame is lost, counted */
        }
        if (max_cycles > 0.0 && (double)c.n.cycles >= max_cycles) {
            end = "max cycles";
            break;
        }
    }
    if (g_stop) {
        end = g_signal == SIGTERM ? "SIGTERM" : "SIGINT";
    }
    if (bus_error != NULL) {
        end = "bus error";
        rc = 1;
        fprintf(stderr, "hoap3_ctl: bus %s failed (%s) after %llu cycles; stopped\n", bus,
                bus_error, (unsigned long long)c.n.cycles);
    }
    canio_close(h);
    report_json(stdout, &c, bus, feedback, end, bus_error);
    return rc;
}

/* The JSON line of counters a controller prints at exit. */
#include <stdio.h>

#include "report.h"

/* `s` as a JSON string (quotes, backslashes and control characters escaped). */
static void json_string(FILE *out, const char *s)
{
    fputc('"', out);
    for (; *s; s++) {
        unsigned char ch = (unsigned char)*s;
        if (ch == '"' || ch == '\\') {
            fprintf(out, "\\%c", ch);
        } else if (ch < 0x20) {
            fprintf(out, "\\u%04x", ch);
        } else {
            fputc(ch, out);
        }
    }
    fputc('"', out);
}

void report_json(FILE *out, const struct ctl *c, const char *bus, int feedback, const char *end,
                 const char *bus_error)
{
    const struct ctl_counts *n = &c->n;
    const struct law_gains *g = &c->law.g;
    fprintf(out, "{\"controller\": \"hoap3_ctl\", \"profile\": \"%s\", \"bus\": ", c->p->name);
    json_string(out, bus);
    fprintf(out, ", \"feedback\": %s, \"end\": \"%s\", ", feedback ? "true" : "false", end);
    fprintf(out, "\"cycles\": %llu, \"late\": %llu, \"syncs\": %llu, ",
           (unsigned long long)n->cycles, (unsigned long long)n->late,
           (unsigned long long)n->syncs);
    if (c->have_sync) {
        fprintf(out, "\"last_sync_cycle\": %lu, ", (unsigned long)c->sync_cycle);
    } else {
        fprintf(out, "\"last_sync_cycle\": null, ");
    }
    fprintf(out, "\"frames_received\": %llu, \"frames_lost\": %llu, \"frames_rejected\": %llu, ",
           (unsigned long long)n->received, (unsigned long long)n->lost,
           (unsigned long long)ctl_rejected(c));
    fprintf(out, "\"rejected\": {\"unknown_id\": %llu, \"bad_length\": %llu, \"corrupted\": %llu, "
           "\"repeated\": %llu, \"reordered\": %llu}, ",
           (unsigned long long)n->unknown_id, (unsigned long long)n->bad_length,
           (unsigned long long)n->corrupted, (unsigned long long)n->repeated,
           (unsigned long long)n->reordered);
    fprintf(out, "\"stale\": %llu, \"incomplete\": %llu, \"own_echo_ignored\": %llu, "
           "\"robot_restarts\": %llu, \"send_errors\": %llu, \"compute_us_max\": %lu, ",
           (unsigned long long)n->stale, (unsigned long long)n->incomplete,
           (unsigned long long)n->own_echo_ignored, (unsigned long long)n->robot_restarts,
           (unsigned long long)n->send_errors, (unsigned long)n->compute_us_max);
    fprintf(out, "\"gains\": {\"kp_pitch\": %.17g, \"kp_roll\": %.17g, \"tau_s\": %.17g, "
           "\"slope_tau_s\": %.17g}, ",
           g->kp_pitch, g->kp_roll, g->tau_s, g->slope_tau_s);
    if (c->have_status) {
        fprintf(out, "\"robot_status\": {\"fell\": %s, \"servo_hold\": %s, \"frames_rejected\": %u, "
               "\"deadline_misses\": %u, \"commands_late\": %u, \"commands_rejected\": %u}, ",
               c->status.fell ? "true" : "false", c->status.servo_hold ? "true" : "false",
               c->status.frames_rejected, c->status.deadline_misses, c->status.commands_late,
               c->status.commands_rejected);
    } else {
        fprintf(out, "\"robot_status\": null, ");
    }
    if (bus_error) {
        fprintf(out, "\"bus_error\": ");
        json_string(out, bus_error);
        fprintf(out, "}\n");
    } else {
        fprintf(out, "\"bus_error\": null}\n");
    }
    fflush(out);
}


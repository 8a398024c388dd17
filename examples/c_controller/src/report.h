/* The JSON line of counters a controller prints at exit (needs stdio). */
#ifndef HIL_REPORT_H
#define HIL_REPORT_H

#include <stdio.h>

#include "controller.h"

/* One JSON object on one line: the counters of `c`, how the run ended, the bus error if any. */
void report_json(FILE *out, const struct ctl *c, const char *bus, int feedback, const char *end,
                 const char *bus_error);

#endif

/* The launcher's messages and resource URIs (log.c): what every other unit of the launcher uses. */
#ifndef CABLE_LAUNCHER_LOG_H
#define CABLE_LAUNCHER_LOG_H

#include <stddef.h>

#include "fmi2.h"

/* A message of the launcher's own, to the host's logger (printf format). */
void say(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, const char *format, ...)
    __attribute__((format(printf, 4, 5)));

/* The file path of an FMI 2.0 resource URI (file:/p, file://localhost/p, file:///p,
 * %-escapes decoded): 1, or 0 if it is not a local file URI. */
int uri_to_path(const char *uri, char *out, size_t n);

/* One message to the host's logger as it is (no format: '%' escaped), with its category. */
void emit(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, const char *category,
          const char *message);

/* The log category of a status ("logStatusError", ...; "logAll" for fmi2OK). */
const char *status_category(fmi2Status status);

#endif

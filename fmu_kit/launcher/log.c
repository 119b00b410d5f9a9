/* The launcher's messages to the host and its resource URIs: the helpers every other unit uses.
 *
 * say() and emit() send a message to the host's logger, uri_to_path() reads an FMI resource
 * location; attaching is the instance being created. They depend on nothing else of the
 * launcher, so that runtime.c, proxy.c, fastpath.c and record.c include this unit (log.h)
 * rather than each other.
 */
#define _GNU_SOURCE
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "launcher.h"

Launcher *attaching;

/* --- messages ------------------------------------------------------------------------ */

/* Send one message to the host. The FMI logger takes a printf format: escape '%'. */
void emit(const fmi2CallbackFunctions *host, const char *name, fmi2Status status,
                 const char *category, const char *message)
{
    if (!host->logger) return;
    if (!strchr(message, '%')) {
        host->logger(host->componentEnvironment, name, status, category, message);
        return;
    }
    size_t n = strlen(message);
    char *escaped = malloc(2 * n + 1);
    if (!escaped) return;
    char *out = escaped;
    for (const char *p = message; *p; p++) {
        if (*p == '%') *out++ = '%';
        *out++ = *p;
    }
    *out = '\0';
    host->logger(host->componentEnvironment, name, status, category, escaped);
    free(escaped);
}

const char *status_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* A message of the launcher's own. */
void say(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, const char *format, ...)
{
    char message[4096];
    va_list ap;
    va_start(ap, format);
    vsnprintf(message, sizeof message, format, ap);
    va_end(ap);
    emit(host, name ? name : "", status, status_category(status), message);
}

/* --- the resource location ---------------------------------------------------------- */

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

int uri_to_path(const char *uri, char *out, size_t n)
{
    if (!uri || strncasecmp(uri, "file:", 5) != 0 || n < 2) return 0;
    const char *p = uri + 5;
    /* file:///p and file://localhost/p (an authority), or file:/p (none); RFC 8089 */
    if (strncmp(p, "//", 2) == 0) {
        p += 2;
        if (strncasecmp(p, "localhost", 9) == 0 && (p[9] == '/' || p[9] == '\0')) p += 9;
        if (*p != '/') return 0; /* another host */
    } else if (*p != '/') {
        return 0;
    }
    size_t k = 0;
    for (; *p && *p != '?' && *p != '#'; p++) {
        if (k + 1 >= n) return 0;
        int hi = p[0] == '%' ? hex_value(p[1]) : -1, lo = hi >= 0 ? hex_value(p[2]) : -1;
        if (hi >= 0 && lo >= 0) {
            if (hi == 0 && lo == 0) return 0; /* %00 would cut the path */
            out[k++] = (char)(hi * 16 + lo);
            p += 2;
        } else {
            out[k++] = *p;
        }
    }
    out[k] = '\0';
    while (k > 1 && out[k - 1] == '/') out[--k] = '\0';
    return 1;
}

/* The FMI 2.0 types and functions the test hosts call (host.c, threads.c), written from the
 * standard with no official header, and loading them from an FMU's binary.
 * The hosts share no code with the launcher they test. */
#ifndef TESTS_FMI_HOST_H
#define TESTS_FMI_HOST_H

#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

typedef void *fmi2Component;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef struct {
    void (*logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

typedef struct {
    fmi2Component (*Instantiate)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *,
                                 int, int);
    void (*FreeInstance)(fmi2Component);
    fmi2Status (*SetupExperiment)(fmi2Component, int, double, double, int, double);
    fmi2Status (*EnterInitializationMode)(fmi2Component);
    fmi2Status (*ExitInitializationMode)(fmi2Component);
    fmi2Status (*Terminate)(fmi2Component);
    fmi2Status (*SetReal)(fmi2Component, const fmi2ValueReference *, size_t, const double *);
    fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, double *);
    fmi2Status (*SetInteger)(fmi2Component, const fmi2ValueReference *, size_t, const int *);
    fmi2Status (*GetInteger)(fmi2Component, const fmi2ValueReference *, size_t, int *);
    fmi2Status (*SetBoolean)(fmi2Component, const fmi2ValueReference *, size_t, const int *);
    fmi2Status (*GetBoolean)(fmi2Component, const fmi2ValueReference *, size_t, int *);
    fmi2Status (*SetString)(fmi2Component, const fmi2ValueReference *, size_t, const char *const *);
    fmi2Status (*GetString)(fmi2Component, const fmi2ValueReference *, size_t, const char **);
    fmi2Status (*DoStep)(fmi2Component, double, double, int);
    fmi2Status (*GetStatus)(fmi2Component, fmi2StatusKind, fmi2Status *);
    fmi2Status (*GetRealStatus)(fmi2Component, fmi2StatusKind, double *);
    fmi2Status (*GetIntegerStatus)(fmi2Component, fmi2StatusKind, int *);
    fmi2Status (*GetBooleanStatus)(fmi2Component, fmi2StatusKind, int *);
    fmi2Status (*GetStringStatus)(fmi2Component, fmi2StatusKind, const char **);
    fmi2Status (*SetDebugLogging)(fmi2Component, int, size_t, const char *const *);
    fmi2Status (*GetFMUstate)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*SetFMUstate)(fmi2Component, fmi2FMUstate);
    fmi2Status (*FreeFMUstate)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*SerializedFMUstateSize)(fmi2Component, fmi2FMUstate, size_t *);
    fmi2Status (*SerializeFMUstate)(fmi2Component, fmi2FMUstate, char *, size_t);
    fmi2Status (*DeSerializeFMUstate)(fmi2Component, const char *, size_t, fmi2FMUstate *);
} Api;

static inline int load_api(void *h, Api *api)
{
#define GET(fn) if (!(*(void **)&api->fn = dlsym(h, "fmi2" #fn))) { printf("missing fmi2" #fn "\n"); return 0; }
    GET(Instantiate) GET(FreeInstance) GET(SetupExperiment) GET(EnterInitializationMode)
    GET(ExitInitializationMode) GET(Terminate) GET(SetReal) GET(GetReal) GET(SetInteger) GET(GetInteger)
    GET(SetBoolean) GET(GetBoolean) GET(SetString) GET(GetString) GET(DoStep) GET(GetStatus) GET(GetRealStatus)
    GET(GetIntegerStatus) GET(GetBooleanStatus) GET(GetStringStatus) GET(SetDebugLogging) GET(GetFMUstate)
    GET(SetFMUstate) GET(FreeFMUstate) GET(SerializedFMUstateSize) GET(SerializeFMUstate) GET(DeSerializeFMUstate)
    return 1;
}

/* The FMU's log messages, printed as "LOG <status> <category>: <message>", one whole line each
 * (stdout's lock: several threads may log at once). */
static void logger(void *env, const char *name, fmi2Status status, const char *category, const char *message, ...)
{
    (void)env;
    (void)name;
    va_list ap;
    va_start(ap, message);
    flockfile(stdout);
    printf("LOG %d %s: ", (int)status, category ? category : "(null)");
    vprintf(message, ap);
    printf("\n");
    funlockfile(stdout);
    va_end(ap);
}

static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static inline double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/* "1,2,3" -> value references (at most max); how many */
static inline size_t parse_vrs(const char *text, fmi2ValueReference *out, size_t max)
{
    size_t n = 0;
    for (char *p = (char *)text; *p && n < max; p++) {
        out[n++] = (fmi2ValueReference)strtoul(p, &p, 10);
        if (!*p) break;
    }
    return n;
}

#endif

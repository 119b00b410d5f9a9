/* The FMI 3.0 face of the launcher (see README.md here): every fmi3 function of a co-simulation
 * FMU, each answered by the FMI 2.0 launcher's fmi2 function it corresponds to.
 *
 * The FMI 3.0 FMU carries the same model as the FMI 2.0 one (the same pythonfmu slave, the same
 * descriptor and C step), and this file is compiled together with the launcher's own sources
 * (the .c files of fmu_kit/launcher), so that the fmi2 functions it calls are the very ones of the FMI 2.0
 * FMU: the fast path (fmi3SetFloat64 / fmi3DoStep / fmi3GetFloat64 -> fmi2SetReal / fmi2DoStep /
 * fmi2GetReal -> fast_*), the checks, the states and the bundled runtime are theirs. A version
 * script keeps only the fmi3 functions (and the launcher lock) exported.
 *
 * What is FMI 3.0's own is done here:
 *   - the arrays: resources/fmi3_variables.txt (written by the build) maps each FMI 3.0 value
 *     reference to the FMI 2.0 scalars it holds, in order; `time` (the independent variable) is
 *     read from the model's descriptor, `n` (the structural parameter, UInt64) is the build's N;
 *   - the modes the FMI 2.0 machine lacks: Configuration Mode (only `n` may be set there, and
 *     only to its one allowed value, min = max = N); no Event Mode is declared, so every event
 *     and clock function, Model Exchange and Scheduled Execution are refused with a message;
 *   - fmi3InstantiateCoSimulation's plain resource path, turned into the file URI fmi2 takes;
 *   - the log callback (no instance name, no printf format), and the FMI 2.0 call names in the
 *     model's messages, renamed to their FMI 3.0 counterparts.
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "launcher.h"
#include "fmi3Functions.h"

/* the FMI 2.0 launcher's functions (proxy.c, states.c): hidden in this library */
fmi2InstantiateTYPE fmi2Instantiate;
fmi2FreeInstanceTYPE fmi2FreeInstance;
fmi2DoStepTYPE fmi2DoStep;
fmi2SetDebugLoggingTYPE fmi2SetDebugLogging;
#define DECLARE_FMI2(name, params, args) fmi2Status fmi2##name params;
FMI2_STATUS_FUNCTIONS(DECLARE_FMI2)

#define MAGIC3 0x33554d46u /* "FMU3" */
#define MAX_VR3 4096
#define STACK_VALUES 256
#define MAP_FILE "fmi3_variables.txt"

/* --- the variable map ---------------------------------------------------------------- */

enum { KIND_NONE, KIND_FLOAT64, KIND_TIME, KIND_SIZE };

typedef struct {
    unsigned char kind;
    unsigned int count;       /* values it holds */
    fmi2ValueReference *refs; /* the FMI 2.0 scalars, in order (KIND_FLOAT64) */
    char name[32];
} Var3;

static Var3 vars[MAX_VR3];
static int map_loaded;
static unsigned long long n_masses; /* the structural parameter n, as built */

/* resources/fmi3_variables.txt: "<vr> float64|time|size <name> <count> [<fmi2 vr> ...]" per line */
static int load_map(const char *root)
{
    if (map_loaded) return 1;
    char file[PATH_MAX + 64], line[8192];
    snprintf(file, sizeof file, "%s/resources/" MAP_FILE, root);
    FILE *f = fopen(file, "r");
    if (!f) return 0;
    int ok = 1;
    while (ok && fgets(line, sizeof line, f)) {
        if (line[0] == '#' || line[0] == '\n') continue;
        char kind[16], name[32];
        unsigned vr, count;
        int used = 0;
        if (sscanf(line, "%u %15s %31s %u%n", &vr, kind, name, &count, &used) != 4 || vr >= MAX_VR3 || !count) {
            ok = 0;
            break;
        }
        Var3 *v = &vars[vr];
        snprintf(v->name, sizeof v->name, "%s", name);
        v->count = count;
        if (strcmp(kind, "time") == 0) v->kind = KIND_TIME;
        else if (strcmp(kind, "size") == 0) {
            v->kind = KIND_SIZE;
            n_masses = count;
        } else if (strcmp(kind, "float64") == 0) {
            v->kind = KIND_FLOAT64;
            v->refs = calloc(count, sizeof *v->refs);
            const char *p = line + used;
            for (unsigned i = 0; ok && i < count; i++) {
                int step = 0;
                ok = v->refs && sscanf(p, "%u%n", &v->refs[i], &step) == 1;
                p += step;
            }
        } else {
            ok = 0;
        }
    }
    fclose(f);
    map_loaded = ok;
    return ok;
}

/* --- the instance -------------------------------------------------------------------- */

typedef struct {
    unsigned magic;
    Launcher *L;                   /* the FMI 2.0 launcher's instance */
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    fmi2CallbackFunctions to_fmi2; /* its logger calls relay3 with this instance */
    int configuration;             /* in Configuration Mode */
} Fmu3;

/* The FMI 2.0 names in messages, and what they are called here. */
static const char *const RENAMED[][2] = {
    {"fmi2SetupExperiment", "fmi3EnterInitializationMode"},
    {"fmi2EnterInitializationMode", "fmi3EnterInitializationMode"},
    {"fmi2ExitInitializationMode", "fmi3ExitInitializationMode"},
    {"fmi2SetReal", "fmi3SetFloat64"},
    {"fmi2GetReal", "fmi3GetFloat64"},
    {"fmi2GetFMUstate", "fmi3GetFMUState"},
    {"fmi2SetFMUstate", "fmi3SetFMUState"},
    {"fmi2FreeFMUstate", "fmi3FreeFMUState"},
    {"fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"},
    {"fmi2SerializeFMUstate", "fmi3SerializeFMUState"},
    {"fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"},
    {"fmi2Status", "fmi3Status"},
    {"fmi2Error", "fmi3Error"},
    {"fmi2Fatal", "fmi3Fatal"},
    {"fmi2", "fmi3"}, /* the rest keep their names: fmi3DoStep, fmi3Terminate, fmi3Reset, ... */
};

static void rename_calls(const char *in, char *out, size_t n)
{
    size_t k = 0;
    while (*in && k + 1 < n) {
        size_t i, len = 0;
        for (i = 0; i < sizeof RENAMED / sizeof *RENAMED; i++)
            if (strncmp(in, RENAMED[i][0], (len = strlen(RENAMED[i][0]))) == 0) break;
        if (i < sizeof RENAMED / sizeof *RENAMED) {
            k += (size_t)snprintf(out + k, n - k, "%s", RENAMED[i][1]);
            if (k >= n) k = n - 1;
            in += len;
        } else {
            out[k++] = *in++;
        }
    }
    out[k] = '\0';
}

/* The FMI 2.0 layer's logger: one formatted message to the host's log callback. */
static void relay3(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String format, ...)
{
    (void)name;
    Fmu3 *F = env;
    if (!F || !F->log || !format) return;
    char text[4096], renamed[4608];
    va_list ap;
    va_start(ap, format);
    vsnprintf(text, sizeof text, format, ap);
    va_end(ap);
    rename_calls(text, renamed, sizeof renamed);
    F->log(F->env, status == fmi2Pending ? fmi3OK : (fmi3Status)status, category ? category : "logAll", renamed);
}

static void say3(Fmu3 *F, fmi3Status status, const char *format, ...)
{
    if (!F->log) return;
    char text[4096];
    va_list ap;
    va_start(ap, format);
    vsnprintf(text, sizeof text, format, ap);
    va_end(ap);
    F->log(F->env, status, status >= fmi3Error ? "logStatusError" : "logAll", text);
}

static Fmu3 *live(fmi3Instance instance)
{
    Fmu3 *F = instance;
    return F && F->magic == MAGIC3 ? F : NULL;
}

/* The instance, or NULL (the call then returns fmi3Error): not one of ours, or in Configuration
 * Mode, where only n, fmi3ExitConfigurationMode, fmi3SetDebugLogging, fmi3Reset and
 * fmi3FreeInstance are allowed. */
static Fmu3 *usable3(fmi3Instance instance, const char *call)
{
    Fmu3 *F = live(instance);
    if (F && F->configuration) {
        say3(F, fmi3Error, "%s is not allowed in Configuration Mode (only fmi3GetUInt64/fmi3SetUInt64 of n, "
             "fmi3ExitConfigurationMode)", call);
        return NULL;
    }
    return F;
}

static fmi3Status null3(Fmu3 *F, const char *call, const char *argument)
{
    say3(F, fmi3Error, "%s: %s must not be NULL", call, argument);
    return fmi3Error;
}

static const char *path_to_uri(const char *path, char *out, size_t n)
{
    static const char hex[] = "0123456789ABCDEF";
    size_t k = (size_t)snprintf(out, n, "file://");
    for (const unsigned char *p = (const unsigned char *)path; *p && k + 4 < n; p++) {
        if (isalnum(*p) || strchr("/-._~", *p)) {
            out[k++] = (char)*p;
        } else {
            out[k++] = '%';
            out[k++] = hex[*p >> 4];
            out[k++] = hex[*p & 15];
        }
    }
    out[k] = '\0';
    return out;
}

/* --- creation, modes -------------------------------------------------------------------- */

FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference requiredIntermediateVariables[], size_t nRequiredIntermediateVariables,
    fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
    fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)earlyReturnAllowed, (void)intermediateUpdate, (void)requiredIntermediateVariables;
    Fmu3 *F = calloc(1, sizeof *F);
    if (!F) return NULL;
    F->env = instanceEnvironment;
    F->log = logMessage;
    if (eventModeUsed) {
        say3(F, fmi3Error, "fmi3InstantiateCoSimulation: eventModeUsed = true, but this FMU declares no Event "
             "Mode (hasEventMode=\"false\")");
        free(F);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        say3(F, fmi3Error, "fmi3InstantiateCoSimulation: nRequiredIntermediateVariables = %zu, but this FMU "
             "provides no intermediate update (providesIntermediateUpdate=\"false\")", nRequiredIntermediateVariables);
        free(F);
        return NULL;
    }
    F->magic = MAGIC3;
    F->to_fmi2.logger = relay3;
    F->to_fmi2.allocateMemory = calloc;
    F->to_fmi2.freeMemory = free;
    F->to_fmi2.componentEnvironment = F;
    char uri[3 * PATH_MAX + 16];
    const char *location = resourcePath && *resourcePath ? path_to_uri(resourcePath, uri, sizeof uri) : NULL;
    F->L = fmi2Instantiate(instanceName, fmi2CoSimulation, instantiationToken, location, &F->to_fmi2,
                           visible, loggingOn);
    launcher_lock(); /* the map is read once per process: instances may be created on several threads */
    int mapped = F->L && load_map(root_dir);
    launcher_unlock();
    if (F->L && !mapped) {
        say3(F, fmi3Error, "fmi3InstantiateCoSimulation: %s/resources/" MAP_FILE " is missing or unreadable; "
             "rebuild the FMU with `cosim build --fmi 3`", root_dir);
        fmi2FreeInstance(F->L);
        F->L = NULL;
    }
    if (!F->L) {
        F->magic = 0;
        free(F);
        return NULL;
    }
    return F;
}

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                                      fmi3LogMessageCallback logMessage)
{
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    if (logMessage) logMessage(env, fmi3Error, "logStatusError", "fmi3InstantiateModelExchange: this FMU supports "
                               "co-simulation only");
    return NULL;
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
    fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lockPreemption,
    fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage) logMessage(env, fmi3Error, "logStatusError", "fmi3InstantiateScheduledExecution: this FMU "
                               "supports co-simulation only");
    return NULL;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance instance)
{
    Fmu3 *F = live(instance);
    if (!F) return;
    fmi2FreeInstance(F->L);
    F->magic = 0;
    free(F);
}

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                                           const fmi3String categories[])
{
    Fmu3 *F = live(instance);
    if (!F) return fmi3Error;
    return (fmi3Status)fmi2SetDebugLogging(F->L, loggingOn, nCategories, categories);
}

FMI3_Export fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    Fmu3 *F = usable3(instance, "fmi3EnterConfigurationMode");
    if (!F) return fmi3Error;
    const DescState *st = F->L->shared.state;
    if (!st || st->mode != 0 || F->L->dead) {
        say3(F, fmi3Error, "fmi3EnterConfigurationMode is allowed only when just instantiated");
        return fmi3Error;
    }
    F->configuration = 1;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    Fmu3 *F = live(instance);
    if (!F) return fmi3Error;
    if (!F->configuration) {
        say3(F, fmi3Error, "fmi3ExitConfigurationMode is allowed only in Configuration Mode");
        return fmi3Error;
    }
    F->configuration = 0;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                                   fmi3Float64 tolerance, fmi3Float64 startTime,
                                                   fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    Fmu3 *F = usable3(instance, "fmi3EnterInitializationMode");
    if (!F) return fmi3Error;
    fmi2Status s = fmi2SetupExperiment(F->L, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
    if (s >= fmi2Error) return (fmi3Status)s;
    fmi2Status t = fmi2EnterInitializationMode(F->L);
    return (fmi3Status)(t > s ? t : s);
}

FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    Fmu3 *F = usable3(instance, "fmi3ExitInitializationMode");
    return F ? (fmi3Status)fmi2ExitInitializationMode(F->L) : fmi3Error;
}

FMI3_Export fmi3Status fmi3Terminate(fmi3Instance instance)
{
    Fmu3 *F = usable3(instance, "fmi3Terminate");
    return F ? (fmi3Status)fmi2Terminate(F->L) : fmi3Error;
}

FMI3_Export fmi3Status fmi3Reset(fmi3Instance instance)
{
    Fmu3 *F = live(instance);
    if (!F) return fmi3Error;
    F->configuration = 0;
    return (fmi3Status)fmi2Reset(F->L);
}

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                                  fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                  fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                                  fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    Fmu3 *F = usable3(instance, "fmi3DoStep");
    if (!F) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return null3(F, "fmi3DoStep", !eventHandlingNeeded ? "eventHandlingNeeded" : !terminateSimulation
                     ? "terminateSimulation" : !earlyReturn ? "earlyReturn" : "lastSuccessfulTime");
    fmi2Status s = fmi2DoStep(F->L, currentCommunicationPoint, communicationStepSize,
                              noSetFMUStatePriorToCurrentPoint);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    const DescState *st = F->L->shared.state;
    *lastSuccessfulTime = st ? st->time : currentCommunicationPoint;
    return (fmi3Status)s;
}

/* --- values ------------------------------------------------------------------------------ */

/* The FMI 2.0 value references of `vrs` (Float64 variables only; `time` is NULL's place, -1),
 * into refs (count returned), or -1 after a message. */
static long expand(Fmu3 *F, const char *call, const fmi3ValueReference vrs[], size_t nvr, size_t n_values,
                   fmi2ValueReference *refs, size_t room, int *has_time)
{
    size_t k = 0;
    *has_time = 0;
    for (size_t i = 0; i < nvr; i++) {
        const Var3 *v = vrs[i] < MAX_VR3 ? &vars[vrs[i]] : NULL;
        if (!v || (v->kind != KIND_FLOAT64 && v->kind != KIND_TIME)) {
            say3(F, fmi3Error, "%s: no Float64 variable has value reference %u", call, vrs[i]);
            return -1;
        }
        if (k + v->count > n_values) break;
        if (v->kind == KIND_TIME) {
            *has_time = 1;
            k += 1;
            continue;
        }
        if (room) memcpy(refs + k, v->refs, v->count * sizeof *refs);
        k += v->count;
    }
    size_t need = 0;
    for (size_t i = 0; i < nvr; i++) need += vars[vrs[i]].count;
    if (need != n_values) {
        say3(F, fmi3Error, "%s: nValues = %zu, but the %zu value references hold %zu values", call, n_values, nvr,
             need);
        return -1;
    }
    return (long)k;
}

static fmi3Status float64_io(fmi3Instance instance, const char *call, const fmi3ValueReference vrs[], size_t nvr,
                             fmi3Float64 *values, size_t n_values, int set)
{
    Fmu3 *F = usable3(instance, call);
    if (!F) return fmi3Error;
    if (nvr > 0 && !vrs) return null3(F, call, "valueReferences");
    if (n_values > 0 && !values) return null3(F, call, "values");
    fmi2ValueReference stack[STACK_VALUES], *refs = n_values <= STACK_VALUES ? stack : malloc(n_values * sizeof *refs);
    if (!refs) return fmi3Error;
    int has_time;
    long k = expand(F, call, vrs, nvr, n_values, refs, n_values, &has_time);
    fmi3Status s = fmi3Error;
    if (k >= 0 && has_time && set) {
        say3(F, fmi3Error, "%s: time is the independent variable; it cannot be set", call);
    } else if (k >= 0 && !has_time) {
        s = set ? (fmi3Status)fmi2SetReal(F->L, refs, n_values, values)
                : (fmi3Status)fmi2GetReal(F->L, refs, n_values, values);
    } else if (k >= 0) {
        /* time among them: the others by value reference, time from the model's descriptor */
        const DescState *st = F->L->shared.state;
        size_t at = 0;
        s = fmi3OK;
        for (size_t i = 0; i < nvr && s < fmi3Error; i++) {
            const Var3 *v = &vars[vrs[i]];
            if (v->kind == KIND_TIME) {
                values[at++] = st ? st->time : 0.0;
                continue;
            }
            fmi3Status t = (fmi3Status)fmi2GetReal(F->L, v->refs, v->count, values + at);
            if (t > s) s = t;
            at += v->count;
        }
    }
    if (refs != stack) free(refs);
    return s;
}

FMI3_Export fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                      size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    return float64_io(instance, "fmi3GetFloat64", valueReferences, nValueReferences, values, nValues, 0);
}

FMI3_Export fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                      size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    return float64_io(instance, "fmi3SetFloat64", valueReferences, nValueReferences, (fmi3Float64 *)values, nValues,
                      1);
}

/* n, the structural parameter: read anywhere, set in Configuration Mode to its one value */
static int size_refs(Fmu3 *F, const char *call, const fmi3ValueReference vrs[], size_t nvr, size_t n_values)
{
    if (nvr > 0 && !vrs) return null3(F, call, "valueReferences"), 0;
    for (size_t i = 0; i < nvr; i++)
        if (vrs[i] >= MAX_VR3 || vars[vrs[i]].kind != KIND_SIZE) {
            say3(F, fmi3Error, "%s: no UInt64 variable has value reference %u", call, vrs[i]);
            return 0;
        }
    if (n_values != nvr) {
        say3(F, fmi3Error, "%s: nValues = %zu, but the %zu value references hold %zu values", call, n_values, nvr, nvr);
        return 0;
    }
    return 1;
}

FMI3_Export fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, fmi3UInt64 values[], size_t nValues)
{
    Fmu3 *F = live(instance);
    if (!F) return fmi3Error;
    if (nValues > 0 && !values) return null3(F, "fmi3GetUInt64", "values");
    if (!size_refs(F, "fmi3GetUInt64", valueReferences, nValueReferences, nValues)) return fmi3Error;
    for (size_t i = 0; i < nValues; i++) values[i] = n_masses;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, const fmi3UInt64 values[], size_t nValues)
{
    Fmu3 *F = live(instance);
    if (!F) return fmi3Error;
    if (nValues > 0 && !values) return null3(F, "fmi3SetUInt64", "values");
    if (!size_refs(F, "fmi3SetUInt64", valueReferences, nValueReferences, nValues)) return fmi3Error;
    if (nValues > 0 && !F->configuration) {
        say3(F, fmi3Error, "fmi3SetUInt64: n is a structural parameter: it may be set only in Configuration Mode");
        return fmi3Error;
    }
    for (size_t i = 0; i < nValues; i++)
        if (values[i] != n_masses) {
            say3(F, fmi3Error, "fmi3SetUInt64: n = %llu is outside its range [%llu, %llu]: this FMU was built for "
                 "%llu masses (build another with `cosim build --fmi 3 --masses %llu`)", (unsigned long long)values[i],
                 n_masses, n_masses, n_masses, (unsigned long long)values[i]);
            return fmi3Error;
        }
    return fmi3OK;
}

/* The types this FMU has no variable of: an empty call is fine, any value reference is refused. */
static fmi3Status no_variables(fmi3Instance instance, const char *call, const char *type,
                               const fmi3ValueReference vrs[], size_t nvr, const void *values)
{
    Fmu3 *F = usable3(instance, call);
    if (!F) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    if (!vrs) return null3(F, call, "valueReferences");
    if (!values) return null3(F, call, "values");
    say3(F, fmi3Error, "%s: no %s variable has value reference %u", call, type, vrs[0]);
    return fmi3Error;
}

#define NO_VARIABLES(T, CT)                                                                              \
    FMI3_Export fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                      size_t nValueReferences, CT values[], size_t nValues)              \
    {                                                                                                    \
        (void)nValues;                                                                                   \
        return no_variables(instance, "fmi3Get" #T, #T, valueReferences, nValueReferences, values);      \
    }                                                                                                    \
    FMI3_Export fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                      size_t nValueReferences, const CT values[], size_t nValues)        \
    {                                                                                                    \
        (void)nValues;                                                                                   \
        return no_variables(instance, "fmi3Set" #T, #T, valueReferences, nValueReferences, values);      \
    }
NO_VARIABLES(Float32, fmi3Float32)
NO_VARIABLES(Int8, fmi3Int8)
NO_VARIABLES(UInt8, fmi3UInt8)
NO_VARIABLES(Int16, fmi3Int16)
NO_VARIABLES(UInt16, fmi3UInt16)
NO_VARIABLES(Int32, fmi3Int32)
NO_VARIABLES(UInt32, fmi3UInt32)
NO_VARIABLES(Int64, fmi3Int64)
NO_VARIABLES(Boolean, fmi3Boolean)
NO_VARIABLES(String, fmi3String)

FMI3_Export fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueSizes, (void)nValues;
    return no_variables(instance, "fmi3GetBinary", "Binary", valueReferences, nValueReferences, values);
}

FMI3_Export fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                     size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[],
                                     size_t nValues)
{
    (void)valueSizes, (void)nValues;
    return no_variables(instance, "fmi3SetBinary", "Binary", valueReferences, nValueReferences, values);
}

FMI3_Export fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, fmi3Clock values[])
{
    return no_variables(instance, "fmi3GetClock", "Clock", valueReferences, nValueReferences, values);
}

FMI3_Export fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Clock values[])
{
    return no_variables(instance, "fmi3SetClock", "Clock", valueReferences, nValueReferences, values);
}

/* --- FMU states: the FMI 2.0 launcher's own state objects ---------------------------------- */

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    Fmu3 *F = usable3(instance, "fmi3GetFMUState");
    return F ? (fmi3Status)fmi2GetFMUstate(F->L, FMUState) : fmi3Error;
}

FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    Fmu3 *F = usable3(instance, "fmi3SetFMUState");
    return F ? (fmi3Status)fmi2SetFMUstate(F->L, FMUState) : fmi3Error;
}

FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    Fmu3 *F = usable3(instance, "fmi3FreeFMUState");
    return F ? (fmi3Status)fmi2FreeFMUstate(F->L, FMUState) : fmi3Error;
}

FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    Fmu3 *F = usable3(instance, "fmi3SerializedFMUStateSize");
    return F ? (fmi3Status)fmi2SerializedFMUstateSize(F->L, FMUState, size) : fmi3Error;
}

FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                             size_t size)
{
    Fmu3 *F = usable3(instance, "fmi3SerializeFMUState");
    return F ? (fmi3Status)fmi2SerializeFMUstate(F->L, FMUState, (fmi2Byte *)serializedState, size) : fmi3Error;
}

FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                               fmi3FMUState *FMUState)
{
    Fmu3 *F = usable3(instance, "fmi3DeserializeFMUState");
    return F ? (fmi3Status)fmi2DeSerializeFMUstate(F->L, (const fmi2Byte *)serializedState, size, FMUState)
             : fmi3Error;
}

/* --- what this FMU does not declare: refused, with why -------------------------------------- */

static fmi3Status not_declared(fmi3Instance instance, const char *call, const char *why)
{
    Fmu3 *F = live(instance);
    if (!F) return fmi3Error;
    say3(F, fmi3Error, "%s: %s", call, why);
    return fmi3Error;
}

#define NO_EVENTS "this FMU declares no Event Mode and no clocks (hasEventMode=\"false\")"
#define NO_ME "this FMU supports co-simulation only"
#define REFUSED(name, why, ...)                                           \
    FMI3_Export fmi3Status fmi3##name(fmi3Instance instance, __VA_ARGS__) \
    {                                                                     \
        return not_declared(instance, "fmi3" #name, why);                 \
    }
#define REFUSED0(name, why)                                                                                      \
    FMI3_Export fmi3Status fmi3##name(fmi3Instance instance) { return not_declared(instance, "fmi3" #name, why); }

REFUSED0(EnterEventMode, NO_EVENTS)
REFUSED0(EnterStepMode, NO_EVENTS)
REFUSED0(EvaluateDiscreteStates, NO_EVENTS)
REFUSED0(EnterContinuousTimeMode, NO_ME)
REFUSED(UpdateDiscreteStates, NO_EVENTS, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *c, fmi3Boolean *d,
        fmi3Boolean *e, fmi3Float64 *f)
REFUSED(GetIntervalDecimal, NO_EVENTS, const fmi3ValueReference v[], size_t n, fmi3Float64 a[],
        fmi3IntervalQualifier q[])
REFUSED(GetIntervalFraction, NO_EVENTS, const fmi3ValueReference v[], size_t n, fmi3UInt64 a[], fmi3UInt64 b[],
        fmi3IntervalQualifier q[])
REFUSED(GetShiftDecimal, NO_EVENTS, const fmi3ValueReference v[], size_t n, fmi3Float64 a[])
REFUSED(GetShiftFraction, NO_EVENTS, const fmi3ValueReference v[], size_t n, fmi3UInt64 a[], fmi3UInt64 b[])
REFUSED(SetIntervalDecimal, NO_EVENTS, const fmi3ValueReference v[], size_t n, const fmi3Float64 a[])
REFUSED(SetIntervalFraction, NO_EVENTS, const fmi3ValueReference v[], size_t n, const fmi3UInt64 a[],
        const fmi3UInt64 b[])
REFUSED(SetShiftDecimal, NO_EVENTS, const fmi3ValueReference v[], size_t n, const fmi3Float64 a[])
REFUSED(SetShiftFraction, NO_EVENTS, const fmi3ValueReference v[], size_t n, const fmi3UInt64 a[],
        const fmi3UInt64 b[])
REFUSED(ActivateModelPartition, NO_ME, fmi3ValueReference clock, fmi3Float64 t)
REFUSED(CompletedIntegratorStep, NO_ME, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *c)
REFUSED(SetTime, NO_ME, fmi3Float64 t)
REFUSED(SetContinuousStates, NO_ME, const fmi3Float64 x[], size_t n)
REFUSED(GetContinuousStateDerivatives, NO_ME, fmi3Float64 x[], size_t n)
REFUSED(GetEventIndicators, NO_ME, fmi3Float64 x[], size_t n)
REFUSED(GetContinuousStates, NO_ME, fmi3Float64 x[], size_t n)
REFUSED(GetNominalsOfContinuousStates, NO_ME, fmi3Float64 x[], size_t n)
REFUSED(GetNumberOfEventIndicators, NO_ME, size_t *n)
REFUSED(GetNumberOfContinuousStates, NO_ME, size_t *n)
REFUSED(GetOutputDerivatives, "maxOutputDerivativeOrder is 0", const fmi3ValueReference v[], size_t n,
        const fmi3Int32 o[], fmi3Float64 x[], size_t m)
REFUSED(GetDirectionalDerivative, "providesDirectionalDerivatives is false", const fmi3ValueReference u[], size_t nu,
        const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 x[], size_t nx)
REFUSED(GetAdjointDerivative, "providesAdjointDerivatives is false", const fmi3ValueReference u[], size_t nu,
        const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 x[], size_t nx)
REFUSED(GetNumberOfVariableDependencies, "providesPerElementDependencies is false", fmi3ValueReference v, size_t *n)
REFUSED(GetVariableDependencies, "providesPerElementDependencies is false", fmi3ValueReference v, size_t a[],
        fmi3ValueReference b[], size_t c[], fmi3DependencyKind d[], size_t n)

/* The generic pythonfmu proxy (see launcher.h, README.md): the FMU's exported fmi2
 * functions.
 *
 * It loads pythonfmu's wrapper (shipped beside the launcher as libpythonfmu-export.so,
 * after runtime.c made Python available) and forwards every fmi2 function to it, with
 * stricter status handling than the wrapper alone:
 *   - the wrapper is instantiated with logging on and this file's logger, so that its
 *     messages reach the host even when the host turned debug logging off (warnings and
 *     errors always; the rest only as fmi2SetDebugLogging asks);
 *   - a call during which the model logged an error returns fmi2Error (the Python slave
 *     cannot return fmi2Error itself), and a refused fmi2DoStep (pythonfmu's fmi2Discard)
 *     returns fmi2Error;
 *   - a NULL instance gives fmi2Error, and after an fmi2Fatal the instance is dead: later
 *     calls give fmi2Error without reaching the wrapper, whose Python objects are gone
 *     (freeing it then would release them twice, so it is leaked).
 * fmi2SetReal, fmi2GetReal and fmi2DoStep first try the fast path (fastpath.c); the FMU-state
 * functions are in states.c.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <fcntl.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include "launcher.h"
#include "log.h"

/* --- the wrapper's functions ------------------------------------------------------- */

Inner inner;
static int inner_loaded;

static int category_enabled(const Launcher *L, const char *category)
{
    if (L->n_categories == 0) return 1;
    for (size_t i = 0; i < L->n_categories; i++)
        if (strcmp(L->categories[i], "logAll") == 0 || (category && strcmp(L->categories[i], category) == 0))
            return 1;
    return 0;
}

/* The wrapper's logger: note the worst status, pass the message on as the host asked. */
static void relay(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                  fmi2String message, ...)
{
    Launcher *L = env;
    int serious = status >= fmi2Warning && status <= fmi2Fatal;
    if (serious && status > L->worst) L->worst = status;
    if (!message) return;
    /* pythonfmu turns an exception into fmi2Fatal: one that is an interrupt must reach the host */
    if (status == fmi2Fatal && (strstr(message, "KeyboardInterrupt") || strstr(message, "SystemExit")))
        L->fatal_interrupt = 1;
    /* its second run of the entry module was cut short, and it lost the exception: the class
     * is always there otherwise (cable_slave.py) */
    if (status == fmi2Fatal && strstr(message, "[ctor] findClass") && strstr(message, "has no attribute ''"))
        L->lost_exception = 1;
    if (serious || (L->logging_on && category_enabled(L, category)))
        emit(&L->host, name ? name : L->name, status, category ? category : status_category(status), message);
}

/* The status the host sees: a call during which the model logged a problem returns it, and
 * an interrupted call returns fmi2Error, with the interrupt raised again for the host. */
fmi2Status finish(Launcher *L, fmi2Status s)
{
    int how = fast_interrupted(L);
    if (how || L->fatal_interrupt) {
        if (L->fatal_interrupt)
            say(&L->host, L->name, fmi2Error, "fmi2%s: interrupted inside pythonfmu, which gave up the instance",
                L->call);
        else if (how == 1)
            say(&L->host, L->name, fmi2Error, "fmi2%s: interrupted; the call had no effect", L->call);
        else
            say(&L->host, L->name, fmi2Warning, "fmi2%s: interrupted after it took effect; the interrupt is passed on",
                L->call);
        L->fatal_interrupt = 0;
        if (how == 1 && s < fmi2Error) s = fmi2Error;
        if (how == 2 && L->worst < fmi2Warning) L->worst = fmi2Warning;
        /* after the message: raised before it, the interrupt would go off in a Python logger,
         * whose exception ctypes prints and drops */
        python_rearm_interrupt();
    }
    if (s == fmi2Fatal) {
        L->dead = 1;
        return s;
    }
    if (s < fmi2Error && L->worst > s) s = L->worst >= fmi2Error ? fmi2Error : L->worst;
    return s;
}

/* May this call go to the wrapper? Logs why not. */
int usable(Launcher *L, const char *function)
{
    if (!L || L->magic != MAGIC) return 0;
    L->call = function;
    if (L->dead) {
        say(&L->host, L->name, fmi2Error,
            "fmi2%s: this instance stopped at an earlier fmi2Fatal; free it and instantiate a new one",
            function);
        return 0;
    }
    L->worst = fmi2OK;
    L->fatal_interrupt = 0;
    return 1;
}

/* A NULL the call cannot do without. */
fmi2Status null_argument(Launcher *L, const char *argument, size_t nvr)
{
    if (nvr)
        say(&L->host, L->name, fmi2Error, "fmi2%s: %s is NULL with nvr = %zu", L->call, argument, nvr);
    else
        say(&L->host, L->name, fmi2Error, "fmi2%s: %s must not be NULL", L->call, argument);
    return fmi2Error;
}


/* Make Python available, load the wrapper and resolve its functions (once). */
static int load(const fmi2CallbackFunctions *host, const char *name, const char *resource_uri, SavedEnv *env)
{
    void *h = launcher_load(host, name, resource_uri, env);
    if (!h) return 0;
    if (inner_loaded) return 1;
    const char *absent = NULL;
#define RESOLVE(fn)                                                         \
    if (!(*(void **)&inner.fn = dlsym(h, "fmi2" #fn)) && !absent) absent = "fmi2" #fn;
#define RESOLVE_STATUS(fn, params, args) RESOLVE(fn)
    RESOLVE(Instantiate)
    RESOLVE(FreeInstance)
    RESOLVE(DoStep)
    FMI2_STATUS_FUNCTIONS(RESOLVE_STATUS)
    if (absent) {
        say(host, name, fmi2Error, "%s: pythonfmu's wrapper %s/binaries/linux64/" INNER_LIBRARY
            " has no %s. Rebuild the FMU with `cosim build`.",
            record.model ? record.model : "this FMU", root_dir, absent);
        return 0; /* not closed: the wrapper may already have started Python */
    }
    inner_loaded = 1;
    return 1;
}

/* --- the resource location ---------------------------------------------------------- */

/* A folder reached through /proc/self/fd, for paths pythonfmu would garble; kept open for
 * good, because pythonfmu keeps the path on sys.path. */
static const char *stable_alias(const char *path)
{
    static struct { char path[PATH_MAX + 16]; char alias[32]; } known[16];
    static int n_known;
    for (int i = 0; i < n_known; i++)
        if (strcmp(known[i].path, path) == 0) return known[i].alias;
    if (n_known == (int)(sizeof known / sizeof *known)) return NULL;
    int fd = open(path, O_PATH | O_DIRECTORY | O_CLOEXEC);
    if (fd < 0) return NULL;
    snprintf(known[n_known].path, sizeof known[n_known].path, "%s", path);
    snprintf(known[n_known].alias, sizeof known[n_known].alias, "/proc/self/fd/%d", fd);
    return known[n_known++].alias;
}

/* What pythonfmu is given as fmuResourceLocation: file://<path>, the path decoded from any
 * form FMI 2.0 allows. pythonfmu 0.7.0 only cuts "file://" and turns "%20" into a space
 * (file:/p and file://localhost/p made it crash the host), so the path goes unescaped,
 * and one containing "%20" itself goes through /proc/self/fd. The first line of
 * slavemodule.txt, pythonfmu's entry module, goes into `module`. 0 after a message. */
static int resource_location(const fmi2CallbackFunctions *host, const char *name, const char *uri, char *out,
                             size_t n, char *module, size_t module_n)
{
    char path[PATH_MAX + 16], probe[PATH_MAX + 48];
    if (!uri || !*uri) {
        if (!root_dir[0]) {
            say(host, name, fmi2Error, "fmi2Instantiate: fmuResourceLocation is NULL and the FMU's folder is unknown");
            return 0;
        }
        snprintf(path, sizeof path, "%s/resources", root_dir);
    } else if (!uri_to_path(uri, path, sizeof path)) {
        say(host, name, fmi2Error, "fmi2Instantiate: fmuResourceLocation = %s is not a file URI of this machine "
            "(expected file:///path, file:/path or file://localhost/path)", uri);
        return 0;
    }
    snprintf(probe, sizeof probe, "%s/slavemodule.txt", path);
    FILE *f = fopen(probe, "r");
    if (!f) {
        say(host, name, fmi2Error, "fmi2Instantiate: fmuResourceLocation = %s: %s is not this FMU's resources "
            "folder (it has no slavemodule.txt)", uri ? uri : "NULL", path);
        return 0;
    }
    if (!fgets(module, (int)module_n, f)) module[0] = '\0';
    fclose(f);
    module[strcspn(module, "\r\n")] = '\0';
    const char *use = strstr(path, "%20") ? stable_alias(path) : path;
    if (!use) {
        say(host, name, fmi2Error, "fmi2Instantiate: cannot open the resources folder %s", path);
        return 0;
    }
    return snprintf(out, n, "file://%s", use) < (int)n;
}

/* --- the FMI functions -------------------------------------------------------------- */

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }

EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

/* A zeroed instance on cache lines of its own (64-byte aligned, its size rounded up): instances
 * stepped from different threads never share a line, so the fast path's writes to one (the
 * status of the call, the last successful time) do not slow the reads of another (false sharing). */
#define CACHE_LINE 64
static Launcher *new_launcher(void)
{
    size_t size = (sizeof(Launcher) + CACHE_LINE - 1) / CACHE_LINE * CACHE_LINE;
    Launcher *L = aligned_alloc(CACHE_LINE, size);
    if (L) memset(L, 0, size);
    return L;
}

static void free_launcher(Launcher *L)
{
    L->magic = 0;
    for (size_t i = 0; i < L->n_categories; i++) free(L->categories[i]);
    free(L->categories);
    free(L->name);
    free(L);
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    if (!functions || !functions->logger) return NULL;
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation) {
        say(functions, name, fmi2Error, "fmi2Instantiate: this FMU supports co-simulation only (fmuType = %d)",
            (int)fmuType);
        return NULL;
    }
    Launcher *L = new_launcher();
    if (!L || !(L->name = strdup(name))) {
        free(L);
        say(functions, name, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    L->magic = MAGIC;
    L->call = "Instantiate";
    L->host = *functions;
    L->to_inner = *functions;
    L->to_inner.logger = relay;
    L->to_inner.componentEnvironment = L;
    L->logging_on = loggingOn;

    SavedEnv env = {0, NULL, NULL};
    char location[PATH_MAX + 16], module[256] = "", left[1024] = "";
    int interrupted = 0;
    launcher_lock();
    int ok = load(functions, name, fmuResourceLocation, &env);
    if (ok && record.guid && fmuGUID && strcmp(record.guid, fmuGUID) != 0) {
        say(functions, name, fmi2Error, "fmi2Instantiate: fmuGUID %s does not match this FMU's guid %s",
            fmuGUID, record.guid);
        ok = 0;
    }
    if (ok) ok = resource_location(functions, name, fmuResourceLocation, location, sizeof location, module,
                                   sizeof module);
    if (ok) {
        /* logging on, so that the wrapper hands every message to relay() */
        attaching = L;
        fast_offer(module);
        L->inner = inner.Instantiate(instanceName, fmuType, fmuGUID, location, &L->to_inner, visible, fmi2True);
        int pending = fast_withdraw(left, sizeof left);
        attaching = NULL;
        interrupted = L->fatal_interrupt || pending == 2;
        if (L->inner && pending) {
            /* the wrapper's instance may lack the model's log queue (whose messages would be lost) */
            inner.FreeInstance(L->inner);
            L->inner = NULL;
            say(functions, name, fmi2Error, "fmi2Instantiate: %s while pythonfmu completed the instance (%s); "
                "no instance was created", interrupted ? "interrupted" : "an exception", left);
        } else if (!L->inner && interrupted) {
            say(functions, name, fmi2Error, "fmi2Instantiate: interrupted; no instance was created");
        } else if (!L->inner && L->lost_exception) {
            say(functions, name, fmi2Error, "fmi2Instantiate: an exception (an interrupt, or one raised by a profile "
                "or trace function) cut short pythonfmu's run of the entry module %s.py, and pythonfmu dropped "
                "it; no instance was created", module);
        } else if (!L->inner) {
            say(functions, name, fmi2Error,
                "fmi2Instantiate: pythonfmu could not create the model (see the message before); "
                "modules were looked for in the FMU's resources and %s", launcher_searched());
        }
    }
    restore_env(&env);
    launcher_unlock();
    if (!L->inner) {
        fast_release(L);
        free_launcher(L);
        /* last: raised before a message, the interrupt would go off in a Python logger */
        if (interrupted) python_rearm_interrupt();
        return NULL;
    }
    return L;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Launcher *L = c;
    if (!L || L->magic != MAGIC) return;
    if (L->dead) {
        /* the wrapper already released the model's Python objects at the fatal error, and its
         * destructor would release them again: leak the wrapper's instance instead */
        L->magic = 0;
        return;
    }
    inner.FreeInstance(L->inner);
    fast_release(L);
    free_launcher(L);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    Launcher *L = c;
    if (!L || L->magic != MAGIC) return fmi2Error;
    L->call = "SetDebugLogging";
    if (nCategories > 0 && !categories) return null_argument(L, "categories", nCategories);
    char **copy = nCategories ? calloc(nCategories, sizeof *copy) : NULL;
    if (nCategories && !copy) return fmi2Error;
    for (size_t i = 0; i < nCategories; i++) {
        if (!(copy[i] = strdup(categories[i] ? categories[i] : ""))) {
            while (i--) free(copy[i]);
            free(copy);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < L->n_categories; i++) free(L->categories[i]);
    free(L->categories);
    L->categories = copy;
    L->n_categories = nCategories;
    L->logging_on = loggingOn;
    return fmi2OK;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Launcher *L = c;
    if (!usable(L, "DoStep")) return fmi2Error;
    if (fast_do_step(L, currentCommunicationPoint, communicationStepSize)) return fmi2OK;
    L->stepped_directly = 0;
    fmi2Status s = inner.DoStep(L->inner, currentCommunicationPoint, communicationStepSize,
                                noSetFMUStatePriorToCurrentPoint);
    /* the slave's do_step returns False (pythonfmu: fmi2Discard) only when it refuses the step */
    if (s == fmi2Discard) s = fmi2Error;
    return finish(L, s);
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Launcher *L = c;
    if (!usable(L, "SetReal")) return fmi2Error;
    CHECK_ARRAYS
    if (fast_set_real(L, vr, nvr, value)) return fmi2OK;
    return finish(L, inner.SetReal(L->inner, vr, nvr, value));
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Launcher *L = c;
    if (!usable(L, "GetReal")) return fmi2Error;
    CHECK_ARRAYS
    if (fast_get_real(L, vr, nvr, value)) return fmi2OK;
    return finish(L, inner.GetReal(L->inner, vr, nvr, value));
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Launcher *L = c;
    if (!usable(L, "GetRealStatus")) return fmi2Error;
    CHECK_RESULT
    /* pythonfmu's wrapper did not see a step the launcher took directly */
    if (L->stepped_directly && s == fmi2LastSuccessfulTime) {
        *value = L->last_successful;
        return fmi2OK;
    }
    return finish(L, inner.GetRealStatus(L->inner, s, value));
}

EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Launcher *L = c;
    if (!usable(L, "Reset")) return fmi2Error;
    /* pythonfmu replaces the model object: the old descriptor goes, the new model shares anew */
    launcher_lock();
    void *queue = fast_hold_log_queue(L);
    fast_release(L);
    L->stepped_directly = 0;
    attaching = L;
    fast_offer(NULL);
    fmi2Status s = inner.Reset(L->inner);
    char left[1024];
    int pending = fast_withdraw(left, sizeof left);
    attaching = NULL;
    launcher_unlock();
    /* a new model that fails makes the wrapper release the old one's log queue a second time,
     * which the reference held here pays for; else pythonfmu released it once, as it should */
    if (s != fmi2Fatal) fast_drop(queue);
    /* the wrapper came back with an exception set: its new model has no log queue, whose
     * messages would be lost; an interrupt is reported and raised again by finish() */
    if (pending == 1)
        say(&L->host, L->name, fmi2Error, "fmi2Reset: pythonfmu came back with an exception set (%s)", left);
    if (pending == 2) L->fatal_interrupt = 1;
    if (pending) s = fmi2Fatal;
    return finish(L, s);
}

/* The other functions, forwarded: those with arrays check them first, as pythonfmu reads
 * them without looking, and so do the status inquiries their result pointer. */
#define FORWARD_CHECKED(fn, params, args, check) \
    EXPORT fmi2Status fmi2##fn params             \
    {                                             \
        Launcher *L = c;                          \
        if (!usable(L, #fn)) return fmi2Error;    \
        check                                     \
        {                                         \
            fmi2Component c = L->inner;           \
            return finish(L, inner.fn args);      \
        }                                         \
    }
#define FORWARD(fn, params, args) FORWARD_CHECKED(fn, params, args, )
#define FORWARD_ARRAYS(fn, params, args) FORWARD_CHECKED(fn, params, args, CHECK_ARRAYS)
#define FORWARD_RESULT(fn, params, args) FORWARD_CHECKED(fn, params, args, CHECK_RESULT)
#define OWN(fn, params, args)
#define FORWARD_UNLESS_OWN(fn, params, args) FORWARD_##fn(fn, params, args)
#define FORWARD_SetupExperiment FORWARD
#define FORWARD_EnterInitializationMode FORWARD
#define FORWARD_ExitInitializationMode FORWARD
#define FORWARD_Terminate FORWARD
#define FORWARD_Reset OWN
#define FORWARD_GetReal OWN
#define FORWARD_GetInteger FORWARD_ARRAYS
#define FORWARD_GetBoolean FORWARD_ARRAYS
#define FORWARD_GetString FORWARD_ARRAYS
#define FORWARD_SetReal OWN
#define FORWARD_SetInteger FORWARD_ARRAYS
#define FORWARD_SetBoolean FORWARD_ARRAYS
#define FORWARD_SetString FORWARD_ARRAYS
#define FORWARD_GetFMUstate OWN
#define FORWARD_SetFMUstate OWN
#define FORWARD_FreeFMUstate OWN
#define FORWARD_SerializedFMUstateSize OWN
#define FORWARD_SerializeFMUstate OWN
#define FORWARD_DeSerializeFMUstate OWN
#define FORWARD_GetDirectionalDerivative FORWARD
#define FORWARD_SetRealInputDerivatives FORWARD
#define FORWARD_GetRealOutputDerivatives FORWARD
#define FORWARD_CancelStep FORWARD
#define FORWARD_GetStatus FORWARD_RESULT
#define FORWARD_GetRealStatus OWN
#define FORWARD_GetIntegerStatus FORWARD_RESULT
#define FORWARD_GetBooleanStatus FORWARD_RESULT
#define FORWARD_GetStringStatus FORWARD_RESULT
FMI2_STATUS_FUNCTIONS(FORWARD_UNLESS_OWN)

/* Launcher for a pythonfmu co-simulation FMU: the FMU's binaries/linux64/<id>.so.
 *
 * pythonfmu's wrapper (shipped beside this file as libpythonfmu-export.so) does not
 * link libpython: it expects the host process to hold a Python interpreter. This
 * launcher makes the FMU load in any FMI 2.0 host:
 *
 *   1. At fmi2Instantiate it looks for Python in the process. If there is none, it
 *      loads the libpython recorded at build time in resources/python_runtime.txt
 *      with global symbols and sets PYTHONHOME and PYTHONPATH from that record while
 *      the wrapper starts the interpreter (the host's environment is restored after).
 *      If the recorded Python is missing, it logs one message and returns NULL.
 *   2. It loads pythonfmu's wrapper and forwards every fmi2 function to it, with
 *      stricter status handling than the wrapper alone:
 *      - the wrapper is instantiated with logging on and this file's logger, so that
 *        its messages reach the host even when the host turned debug logging off
 *        (warnings and errors always; the rest only as fmi2SetDebugLogging asks);
 *      - a call during which the model logged an error returns fmi2Error (the Python
 *        slave cannot return fmi2Error itself), and a refused fmi2DoStep (pythonfmu's
 *        fmi2Discard) returns fmi2Error;
 *      - a NULL instance gives fmi2Error, and after an fmi2Fatal the instance is dead:
 *        later calls give fmi2Error without reaching the wrapper, whose Python objects
 *        are gone (freeing it then would release them twice, so it is leaked).
 *   3. It resets the wrapper's interpreter state before the process exits, which avoids
 *      a use after free in pythonfmu's exit-time clean-up (see pin()).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2.h"

#define EXPORT __attribute__((visibility("default")))
#define INNER_LIBRARY "libpythonfmu-export.so"
#define RECORD_FILE "python_runtime.txt"
#define MAGIC 0x464d5550u /* "FMUP": marks a live launcher instance */

/* --- the wrapper's functions ------------------------------------------------------- */

#define DECLARE_POINTER(name, params, args) fmi2Status(*name) params;
static struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2DoStepTYPE *DoStep;
    FMI2_STATUS_FUNCTIONS(DECLARE_POINTER)
} inner;
static int inner_loaded;
static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;

/* --- what the build recorded: resources/python_runtime.txt --------------------------- */

typedef struct {
    char *text;           /* the file, with every line's '\n' replaced by '\0' */
    const char *model;    /* model_identifier= */
    const char *guid;     /* guid= */
    const char *version;  /* python_version= */
    const char *libpython;
    const char *home;
    const char *stdlib;
    char *pythonpath;     /* the path= lines, joined with ':' */
    char file[PATH_MAX + 64]; /* where the record was read from */
} Record;

static Record record;
static char root_dir[PATH_MAX]; /* the extracted FMU: binaries/ and resources/ live here */

/* --- memory the model shares ------------------------------------------------------------
 * pythonfmu costs about a microsecond per call before the model's Python runs. The model
 * may share the array holding its inputs and outputs (cable_launcher_share); the launcher
 * then answers the plain case of fmi2SetReal (finite values for shared inputs, while the
 * model accepts inputs) and of fmi2GetReal (shared variables) from that array. Anything
 * else -- a NaN, an unknown reference, a refused mode -- goes to the model as before, so
 * that the model's own checks and messages decide. */

#define SHARED_MAX_VR 1024

typedef struct {
    double *values;         /* the model's two buffers, `stride` values each */
    int stride;
    const int *current;     /* which buffer holds the state now (0 or 1) */
    const int *accepting;   /* nonzero while the model accepts inputs */
    int n_inputs;
    int on;
    void *step;             /* the model's step(t, h) -> bool (a borrowed Python object), or NULL */
    unsigned short slot[SHARED_MAX_VR]; /* valueReference -> 1 + its shared index; 0: not shared */
    int offset[64];         /* shared index -> position in a buffer */
} Shared;

/* The few Python C-API functions the direct step needs, found in the process (a Python
 * host, or the libpython the launcher loaded with RTLD_GLOBAL). */
static struct {
    int (*GILState_Ensure)(void);
    void (*GILState_Release)(int);
    void *(*CallFunction)(void *callable, const char *format, ...);
    void (*DecRef)(void *);
    void (*Err_Clear)(void);
    void *True;
    int ready; /* 1 found, -1 not found */
} py;

static int find_python_api(void)
{
    if (py.ready) return py.ready > 0;
    *(void **)&py.GILState_Ensure = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    *(void **)&py.GILState_Release = dlsym(RTLD_DEFAULT, "PyGILState_Release");
    *(void **)&py.CallFunction = dlsym(RTLD_DEFAULT, "PyObject_CallFunction");
    *(void **)&py.DecRef = dlsym(RTLD_DEFAULT, "Py_DecRef");
    *(void **)&py.Err_Clear = dlsym(RTLD_DEFAULT, "PyErr_Clear");
    py.True = dlsym(RTLD_DEFAULT, "_Py_TrueStruct");
    py.ready = py.GILState_Ensure && py.GILState_Release && py.CallFunction && py.DecRef && py.Err_Clear &&
               py.True ? 1 : -1;
    return py.ready > 0;
}

/* --- one instance -------------------------------------------------------------------- */

typedef struct {
    unsigned magic;
    fmi2Component inner;
    fmi2CallbackFunctions host;     /* the host's callbacks, copied */
    fmi2CallbackFunctions to_inner; /* the host's, with our logger and environment */
    char *name;
    fmi2Boolean logging_on;         /* as the host set it: fmi2Instantiate, fmi2SetDebugLogging */
    size_t n_categories;
    char **categories;              /* empty: every category */
    fmi2Status worst;               /* worst status the wrapper logged during the current call */
    int dead;                       /* the wrapper returned fmi2Fatal */
    Shared shared;                  /* memory the model shares, if it did */
    int stepped_directly;           /* the last fmi2DoStep took the direct path ... */
    fmi2Real last_successful;       /* ... and ended here (fmi2GetRealStatus) */
} Launcher;

/* The instance being created (fmi2Instantiate, fmi2Reset hold load_lock meanwhile): the
 * model's constructor calls cable_launcher_share() from inside that call. */
static Launcher *attaching;

/* Send one message to the host. The FMI logger takes a printf format: escape '%'. */
static void emit(const fmi2CallbackFunctions *host, const char *name, fmi2Status status,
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

static const char *status_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void say(const fmi2CallbackFunctions *host, const char *name, fmi2Status status,
                const char *format, ...) __attribute__((format(printf, 4, 5)));

/* A message of the launcher's own. */
static void say(const fmi2CallbackFunctions *host, const char *name, fmi2Status status,
                const char *format, ...)
{
    char message[4096];
    va_list ap;
    va_start(ap, format);
    vsnprintf(message, sizeof message, format, ap);
    va_end(ap);
    emit(host, name ? name : "", status, status_category(status), message);
}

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
    if (serious || (L->logging_on && category_enabled(L, category)))
        emit(&L->host, name ? name : L->name, status, category ? category : status_category(status), message);
}

/* The status the host sees: a call during which the model logged a problem returns it. */
static inline fmi2Status finish(Launcher *L, fmi2Status s)
{
    if (s == fmi2Fatal) {
        L->dead = 1;
        return s;
    }
    if (s < fmi2Error && L->worst > s) s = L->worst >= fmi2Error ? fmi2Error : L->worst;
    return s;
}

/* May this call go to the wrapper? Logs why not. */
static inline int usable(Launcher *L, const char *function)
{
    if (!L || L->magic != MAGIC) return 0;
    if (L->dead) {
        say(&L->host, L->name, fmi2Error,
            "fmi2%s: this instance stopped at an earlier fmi2Fatal; free it and instantiate a new one",
            function);
        return 0;
    }
    L->worst = fmi2OK;
    return 1;
}

/* --- finding and loading Python ----------------------------------------------------- */

static int is_file(const char *path)
{
    return path && *path && access(path, R_OK) == 0;
}

static void dir_name(char *path)
{
    char *slash = strrchr(path, '/');
    if (slash && slash != path) *slash = '\0';
    else if (slash) slash[1] = '\0';
}

/* The FMU's folder, from where this library was loaded from: <root>/binaries/linux64/x.so */
static int root_from_self(char *out, size_t n)
{
    Dl_info info;
    char real[PATH_MAX];
    if (!dladdr((void *)&root_from_self, &info) || !info.dli_fname) return 0;
    if (!realpath(info.dli_fname, real)) return 0;
    dir_name(real);
    dir_name(real);
    dir_name(real);
    return snprintf(out, n, "%s", real) < (int)n;
}

/* The FMU's folder, from fmuResourceLocation (file:///<root>/resources, percent-encoded) */
static int root_from_uri(const char *uri, char *out, size_t n)
{
    if (!uri || strncmp(uri, "file:", 5) != 0) return 0;
    const char *p = uri + 5;
    if (strncmp(p, "///", 3) == 0) p += 2;
    else if (strncmp(p, "//localhost/", 12) == 0) p += 11;
    else if (strncmp(p, "//", 2) == 0) return 0; /* another host */
    size_t k = 0;
    for (; *p && k + 1 < n; p++) {
        unsigned hex;
        if (p[0] == '%' && p[1] && p[2] && sscanf(p + 1, "%2x", &hex) == 1) {
            out[k++] = (char)hex;
            p += 2;
        } else {
            out[k++] = *p;
        }
    }
    out[k] = '\0';
    while (k > 1 && out[k - 1] == '/') out[--k] = '\0';
    dir_name(out); /* drop "resources" */
    return 1;
}

static int read_record(const char *root)
{
    char file[PATH_MAX + 64];
    snprintf(file, sizeof file, "%s/resources/" RECORD_FILE, root);
    FILE *f = fopen(file, "r");
    if (!f) return 0;
    char *text = NULL;
    size_t size = 0;
    FILE *mem = open_memstream(&text, &size);
    char chunk[4096];
    size_t got;
    while (mem && (got = fread(chunk, 1, sizeof chunk, f)) > 0) fwrite(chunk, 1, got, mem);
    fclose(f);
    if (!mem || fclose(mem) != 0 || !text) return 0;

    Record r;
    memset(&r, 0, sizeof r);
    r.text = text;
    snprintf(r.file, sizeof r.file, "%s", file);
    r.pythonpath = calloc(1, size + 1);
    if (!r.pythonpath) {
        free(text);
        return 0;
    }
    for (char *line = text, *next; line && *line; line = next) {
        next = strchr(line, '\n');
        if (next) *next++ = '\0';
        size_t len = strlen(line);
        if (len && line[len - 1] == '\r') line[len - 1] = '\0';
        char *eq = strchr(line, '=');
        if (line[0] == '#' || !eq) continue;
        *eq = '\0';
        const char *key = line, *value = eq + 1;
        if (strcmp(key, "model_identifier") == 0) r.model = value;
        else if (strcmp(key, "guid") == 0) r.guid = value;
        else if (strcmp(key, "python_version") == 0) r.version = value;
        else if (strcmp(key, "libpython") == 0) r.libpython = value;
        else if (strcmp(key, "home") == 0) r.home = value;
        else if (strcmp(key, "stdlib") == 0) r.stdlib = value;
        else if (strcmp(key, "path") == 0 && *value) {
            if (r.pythonpath[0]) strcat(r.pythonpath, ":");
            strcat(r.pythonpath, value);
        }
    }
    free(record.text);
    free(record.pythonpath);
    record = r;
    return 1;
}

static const char *fix_hint(void)
{
    return "To fix it: rebuild the FMU on this machine with `cosim build`, or install that Python "
           "(and numpy for it) at the recorded paths, or edit libpython=, home=, stdlib= and path= "
           "in the record to point at a Python of the same version";
}

/* "3.11.7 (main, ...)" and "3.11.2" have the same minor version */
static int same_minor_version(const char *a, const char *b)
{
    const char *dot = strchr(a, '.');
    if (!dot) return 0;
    dot = strchr(dot + 1, '.');
    size_t n = dot ? (size_t)(dot - a) : strlen(a);
    return strncmp(a, b, n) == 0 && (b[n] == '.' || b[n] == '\0' || b[n] == ' ');
}

/* What the interpreter needs when this launcher starts it; restored after instantiation. */
typedef struct {
    int set;
    char *home, *path; /* the host's values, or NULL */
} SavedEnv;

static char *dup_env(const char *name)
{
    const char *v = getenv(name);
    return v ? strdup(v) : NULL;
}

static void set_python_env(SavedEnv *saved)
{
    saved->set = 1;
    saved->home = dup_env("PYTHONHOME");
    saved->path = dup_env("PYTHONPATH");
    if (record.home && *record.home) setenv("PYTHONHOME", record.home, 1);
    if (record.pythonpath && *record.pythonpath) {
        if (saved->path && *saved->path) {
            size_t n = strlen(record.pythonpath) + strlen(saved->path) + 2;
            char *joined = malloc(n);
            if (joined) {
                snprintf(joined, n, "%s:%s", record.pythonpath, saved->path);
                setenv("PYTHONPATH", joined, 1);
                free(joined);
            }
        } else {
            setenv("PYTHONPATH", record.pythonpath, 1);
        }
    }
}

static void restore_env(SavedEnv *saved)
{
    if (!saved->set) return;
    if (saved->home) setenv("PYTHONHOME", saved->home, 1);
    else unsetenv("PYTHONHOME");
    if (saved->path) setenv("PYTHONPATH", saved->path, 1);
    else unsetenv("PYTHONPATH");
    free(saved->home);
    free(saved->path);
    saved->set = 0;
}

/* Keep the wrapper working until the process exits.
 *
 * pythonfmu's wrapper keeps its interpreter in a static std::shared_ptr and resets it
 * from an __attribute__((destructor)) function, finalizePythonInterpreter. The wrapper
 * cannot be unloaded (it defines STB_GNU_UNIQUE symbols), so both run at exit(): the
 * C++ static's destructor first (an exit handler), the destructor function later (from
 * _dl_fini), on the destroyed pointer: a use after free that can abort the host at
 * exit (plain pythonfmu has it too). So the launcher calls finalizePythonInterpreter
 * from an exit handler registered after the wrapper's own, which therefore runs before
 * them; they then find the pointer empty. The handler belongs to no library (dso NULL):
 * it is not run when the host unloads the launcher, which would finalise Python while
 * the wrapper stays loaded, and it points into the wrapper, which stays mapped.
 *
 * The launcher itself is made unloadable too, so that a host that loads and unloads
 * the FMU per instance (fmpy) finds the wrapper resolved and the handler registered. */
extern int __cxa_atexit(void (*)(void *), void *, void *);

static void pin(void *wrapper)
{
    void (*finalize)(void) = (void (*)(void))dlsym(wrapper, "finalizePythonInterpreter");
    if (finalize) __cxa_atexit((void (*)(void *))finalize, NULL, NULL);
    Dl_info self;
    if (dladdr((void *)&pin, &self) && self.dli_fname)
        dlopen(self.dli_fname, RTLD_LAZY | RTLD_NOLOAD | RTLD_NODELETE);
}

/* Make Python available and load the wrapper. On failure, log one message and return 0. */
static int load(const fmi2CallbackFunctions *host, const char *name, const char *resource_uri,
                SavedEnv *env)
{
    char from_self[PATH_MAX] = "", from_uri[PATH_MAX] = "";
    int have_self = root_from_self(from_self, sizeof from_self);
    int have_uri = root_from_uri(resource_uri, from_uri, sizeof from_uri);
    const char *root = NULL;
    if (!root_dir[0]) {
        if (have_self && read_record(from_self)) root = from_self;
        else if (have_uri && read_record(from_uri)) root = from_uri;
        else root = have_self ? from_self : (have_uri ? from_uri : NULL);
        if (root) snprintf(root_dir, sizeof root_dir, "%s", root);
    }
    root = root_dir[0] ? root_dir : NULL;
    const char *model = record.model ? record.model : "this FMU";

    int (*is_initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!is_initialized) {
        /* a host without Python: load the one the FMU was built with */
        if (!record.text) {
            say(host, name, fmi2Error,
                "%s cannot start Python: the host process has no Python, and the record of the Python "
                "the FMU was built with is missing (looked for %s/resources/" RECORD_FILE "). "
                "Rebuild the FMU with `cosim build`.",
                model, root ? root : "<the FMU's folder, which was not found>");
            return 0;
        }
        const char *missing = NULL;
        char stdlib_probe[PATH_MAX + 64];
        snprintf(stdlib_probe, sizeof stdlib_probe, "%s/encodings/__init__.py",
                 record.stdlib ? record.stdlib : "");
        if (!record.libpython || !*record.libpython) missing = "libpython";
        else if (!is_file(record.libpython)) missing = record.libpython;
        else if (!is_file(stdlib_probe)) missing = stdlib_probe;
        if (!missing && record.libpython[0]) {
            void *py = dlopen(record.libpython, RTLD_NOW | RTLD_GLOBAL);
            if (py) is_initialized = (int (*)(void))dlsym(py, "Py_IsInitialized");
            if (!is_initialized) {
                const char *why = dlerror();
                say(host, name, fmi2Error,
                    "%s cannot start Python %s: loading %s failed (%s). The host process has no Python "
                    "of its own, so the FMU starts the one it was built with, as recorded in %s. %s.",
                    model, record.version ? record.version : "", record.libpython,
                    why ? why : "no Py_IsInitialized", record.file, fix_hint());
                return 0;
            }
        }
        if (missing) {
            if (strcmp(missing, "libpython") == 0)
                say(host, name, fmi2Error,
                    "%s cannot start Python: the Python it was built with (%s, home %s) has no shared "
                    "libpython, which a host without Python needs (see %s). Rebuild the FMU with a "
                    "Python built with --enable-shared, or run it in a Python host (fmpy, libcosimpy).",
                    model, record.version ? record.version : "?", record.home ? record.home : "?",
                    record.file);
            else
                say(host, name, fmi2Error,
                    "%s cannot start Python %s: %s is missing. The host process has no Python of its own, "
                    "so the FMU starts the one it was built with, as recorded in %s: libpython %s, "
                    "standard library %s, modules from %s. %s.",
                    model, record.version ? record.version : "", missing, record.file, record.libpython,
                    record.stdlib ? record.stdlib : "?", record.pythonpath, fix_hint());
            return 0;
        }
    }
    if (!is_initialized()) {
        if (record.text) set_python_env(env);
    } else if (record.version) {
        const char *(*get_version)(void) = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
        const char *running = get_version ? get_version() : NULL;
        if (running && !same_minor_version(record.version, running))
            say(host, name, fmi2Warning,
                "%s was built with Python %s and runs in the host's Python %.20s: its model must import "
                "there (numpy and the FMU's sources); if it does not, rebuild the FMU with that Python",
                model, record.version, running);
    }

    if (inner_loaded) return 1;
    char library[PATH_MAX + 64];
    snprintf(library, sizeof library, "%s/binaries/linux64/" INNER_LIBRARY, root ? root : ".");
    void *h = dlopen(library, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        const char *why = dlerror();
        say(host, name, fmi2Error, "%s cannot load pythonfmu's wrapper %s: %s. Rebuild the FMU with `cosim build`.",
            model, library, why ? why : "unknown error");
        return 0;
    }
    const char *absent = NULL;
#define RESOLVE(fn)                                                         \
    if (!(*(void **)&inner.fn = dlsym(h, "fmi2" #fn)) && !absent) absent = "fmi2" #fn;
#define RESOLVE_STATUS(fn, params, args) RESOLVE(fn)
    RESOLVE(Instantiate)
    RESOLVE(FreeInstance)
    RESOLVE(DoStep)
    FMI2_STATUS_FUNCTIONS(RESOLVE_STATUS)
    if (absent) {
        say(host, name, fmi2Error, "%s: pythonfmu's wrapper %s has no %s. Rebuild the FMU with `cosim build`.",
            model, library, absent);
        return 0; /* not closed: the wrapper may already have started Python */
    }
    inner_loaded = 1;
    pin(h);
    return 1;
}

/* --- the FMI functions -------------------------------------------------------------- */

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }

EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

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
    Launcher *L = calloc(1, sizeof *L);
    if (!L || !(L->name = strdup(name))) {
        free(L);
        say(functions, name, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    L->magic = MAGIC;
    L->host = *functions;
    L->to_inner = *functions;
    L->to_inner.logger = relay;
    L->to_inner.componentEnvironment = L;
    L->logging_on = loggingOn;

    SavedEnv env = {0, NULL, NULL};
    pthread_mutex_lock(&load_lock);
    int ok = load(functions, name, fmuResourceLocation, &env);
    if (ok && record.guid && fmuGUID && strcmp(record.guid, fmuGUID) != 0) {
        say(functions, name, fmi2Error, "fmi2Instantiate: fmuGUID %s does not match this FMU's guid %s",
            fmuGUID, record.guid);
        ok = 0;
    }
    if (ok) {
        /* logging on, so that the wrapper hands every message to relay() */
        attaching = L;
        L->inner = inner.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &L->to_inner,
                                     visible, fmi2True);
        attaching = NULL;
        if (!L->inner)
            say(functions, name, fmi2Error,
                "fmi2Instantiate: pythonfmu could not create the model (see the message before). "
                "Its Python must import numpy; modules were looked for in the FMU's resources%s%s",
                env.set ? " and " : " and the host's sys.path",
                env.set ? record.pythonpath : "");
    }
    restore_env(&env);
    pthread_mutex_unlock(&load_lock);
    if (!L->inner) {
        free_launcher(L);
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
    L->shared.on = 0;
    inner.FreeInstance(L->inner);
    free_launcher(L);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    Launcher *L = c;
    if (!L || L->magic != MAGIC) return fmi2Error;
    if (nCategories > 0 && !categories) {
        say(&L->host, L->name, fmi2Error, "fmi2SetDebugLogging: nCategories = %zu but categories = NULL",
            nCategories);
        return fmi2Error;
    }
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
    if (L->shared.on && L->shared.step) {
        /* the model's own step, called directly: True means done; anything else (False, an
         * exception) goes the usual way below, where the model says why */
        int gil = py.GILState_Ensure();
        void *r = py.CallFunction(L->shared.step, "dd", currentCommunicationPoint, communicationStepSize);
        int done = r == py.True;
        if (r) py.DecRef(r);
        else py.Err_Clear();
        py.GILState_Release(gil);
        if (done) {
            L->stepped_directly = 1;
            L->last_successful = currentCommunicationPoint + communicationStepSize;
            return fmi2OK;
        }
    }
    L->stepped_directly = 0;
    fmi2Status s = inner.DoStep(L->inner, currentCommunicationPoint, communicationStepSize,
                                noSetFMUStatePriorToCurrentPoint);
    /* the slave's do_step returns False (pythonfmu: fmi2Discard) only when it refuses the step */
    if (s == fmi2Discard) s = fmi2Error;
    return finish(L, s);
}

/* Called by the model, from inside fmi2Instantiate or fmi2Reset: returns 1 if sharing is on.
 * Variable k (valueReference vrs[k]) is values[b * stride + offsets[k]] in buffer b, and
 * *current names the buffer that holds the state; the first n_inputs are inputs, which
 * are written to both buffers. */
EXPORT int cable_launcher_share(double *values, int stride, const int *current, int n_values,
                                const unsigned *vrs, const int *offsets, int n_inputs, const int *accepting,
                                void *step)
{
    Launcher *L = attaching;
    if (!L || L->magic != MAGIC || !values || !current || !vrs || !offsets || !accepting || stride <= 0 ||
        n_values <= 0 || n_values > 64 || n_inputs < 0 || n_inputs > n_values)
        return 0;
    for (int k = 0; k < n_values; k++)
        if (vrs[k] >= SHARED_MAX_VR || offsets[k] < 0 || offsets[k] >= stride) return 0;
    memset(L->shared.slot, 0, sizeof L->shared.slot);
    for (int k = 0; k < n_values; k++) {
        L->shared.slot[vrs[k]] = (unsigned short)(k + 1);
        L->shared.offset[k] = offsets[k];
    }
    L->shared.values = values;
    L->shared.stride = stride;
    L->shared.current = current;
    L->shared.accepting = accepting;
    L->shared.n_inputs = n_inputs;
    L->shared.step = step && find_python_api() ? step : NULL;
    L->shared.on = 1;
    return 1;
}

static inline int shared_slot(const Shared *S, fmi2ValueReference vr)
{
    return vr < SHARED_MAX_VR ? (int)S->slot[vr] - 1 : -1;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Launcher *L = c;
    if (!usable(L, "SetReal")) return fmi2Error;
    Shared *S = &L->shared;
    if (S->on && *S->accepting && vr && value) {
        size_t i;
        for (i = 0; i < nvr; i++) {
            int k = shared_slot(S, vr[i]);
            if (k < 0 || k >= S->n_inputs || !isfinite(value[i])) break;
        }
        if (i == nvr) {
            for (i = 0; i < nvr; i++) {
                int off = S->offset[shared_slot(S, vr[i])];
                S->values[off] = S->values[S->stride + off] = value[i];
            }
            return fmi2OK;
        }
    }
    return finish(L, inner.SetReal(L->inner, vr, nvr, value));
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Launcher *L = c;
    if (!usable(L, "GetReal")) return fmi2Error;
    Shared *S = &L->shared;
    if (S->on && vr && value) {
        size_t i;
        for (i = 0; i < nvr; i++)
            if (shared_slot(S, vr[i]) < 0) break;
        if (i == nvr) {
            const double *z = S->values + (*S->current ? S->stride : 0);
            for (i = 0; i < nvr; i++) value[i] = z[S->offset[shared_slot(S, vr[i])]];
            return fmi2OK;
        }
    }
    return finish(L, inner.GetReal(L->inner, vr, nvr, value));
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Launcher *L = c;
    if (!usable(L, "GetRealStatus")) return fmi2Error;
    /* pythonfmu's wrapper did not see a step the launcher took directly */
    if (L->stepped_directly && s == fmi2LastSuccessfulTime && value) {
        *value = L->last_successful;
        return fmi2OK;
    }
    return finish(L, inner.GetRealStatus(L->inner, s, value));
}

EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Launcher *L = c;
    if (!usable(L, "Reset")) return fmi2Error;
    /* pythonfmu replaces the model object: the old array goes, the new model shares anew */
    pthread_mutex_lock(&load_lock);
    L->shared.on = 0;
    L->stepped_directly = 0;
    attaching = L;
    fmi2Status s = inner.Reset(L->inner);
    attaching = NULL;
    pthread_mutex_unlock(&load_lock);
    return finish(L, s);
}

#define FORWARD(fn, params, args)                 \
    EXPORT fmi2Status fmi2##fn params             \
    {                                             \
        Launcher *L = c;                          \
        if (!usable(L, #fn)) return fmi2Error;    \
        {                                         \
            fmi2Component c = L->inner;           \
            return finish(L, inner.fn args);      \
        }                                         \
    }
#define FORWARD_UNLESS_OWN(fn, params, args) FORWARD_##fn(fn, params, args)
#define FORWARD_SetupExperiment FORWARD
#define FORWARD_EnterInitializationMode FORWARD
#define FORWARD_ExitInitializationMode FORWARD
#define FORWARD_Terminate FORWARD
#define FORWARD_Reset(fn, params, args)
#define FORWARD_GetReal(fn, params, args)
#define FORWARD_GetInteger FORWARD
#define FORWARD_GetBoolean FORWARD
#define FORWARD_GetString FORWARD
#define FORWARD_SetReal(fn, params, args)
#define FORWARD_SetInteger FORWARD
#define FORWARD_SetBoolean FORWARD
#define FORWARD_SetString FORWARD
#define FORWARD_GetFMUstate FORWARD
#define FORWARD_SetFMUstate FORWARD
#define FORWARD_FreeFMUstate FORWARD
#define FORWARD_SerializedFMUstateSize FORWARD
#define FORWARD_SerializeFMUstate FORWARD
#define FORWARD_DeSerializeFMUstate FORWARD
#define FORWARD_GetDirectionalDerivative FORWARD
#define FORWARD_SetRealInputDerivatives FORWARD
#define FORWARD_GetRealOutputDerivatives FORWARD
#define FORWARD_CancelStep FORWARD
#define FORWARD_GetStatus FORWARD
#define FORWARD_GetRealStatus(fn, params, args)
#define FORWARD_GetIntegerStatus FORWARD
#define FORWARD_GetBooleanStatus FORWARD
#define FORWARD_GetStringStatus FORWARD
FMI2_STATUS_FUNCTIONS(FORWARD_UNLESS_OWN)

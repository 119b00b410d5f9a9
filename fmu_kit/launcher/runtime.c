/* Starting Python for the launcher (see launcher.h, README.md).
 *
 * At fmi2Instantiate the launcher looks for Python in the process. A host with Python
 * (fmpy, libcosimpy) keeps its own interpreter. In a host without Python:
 *
 *   - a self-contained FMU (resources/python_runtime.txt says runtime=bundled) carries
 *     its runtime in binaries/linux64: the launcher loads that libpython with global
 *     symbols and starts it isolated (PyConfig: the FMU's standard-library zip and
 *     extension folder only, no site, no environment variables read or changed), then
 *     releases the GIL; pythonfmu's wrapper finds Python running and uses it;
 *   - a --light FMU names an installed Python: the launcher loads that libpython and
 *     starts it with PYTHONHOME and PYTHONPATH set from the record (the host's environment
 *     is restored after), then releases the GIL likewise.
 *
 * The launcher that starts Python marks it (sys._cable_runtime). A self-contained FMU
 * instantiated later in the same process finds that interpreter running and adds its own
 * runtime to sys.path (see join_running()); a Python host's interpreter has no mark and is
 * left as it is.
 *
 * If a file is missing, it logs one message and fails. It also keeps the wrapper working
 * until the process exits (see pin()).
 *
 * Every Python function is looked up with dlsym: the launcher must load (RTLD_NOW) into a
 * host without Python. Python.h is included for the layout of PyConfig only.
 */
#if defined(__has_include)
#if __has_include(<Python.h>)
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define HAVE_PYCONFIG 1
#endif
#endif
#ifndef _GNU_SOURCE
#define _GNU_SOURCE
#endif
#include <dlfcn.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <wchar.h>

#include "launcher.h"
#include "log.h"

char root_dir[PATH_MAX];

static const char *fix_hint(void)
{
    return "To fix it: build the self-contained FMU (`cosim build` without --light), which carries its "
           "Python, or install that Python at the recorded paths, or edit libpython=, home=, stdlib= "
           "and path= in the record to point at a Python of the same version";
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

void restore_env(SavedEnv *saved)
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

/* --- one interpreter, several FMUs ----------------------------------------------------
 *
 * Each FMU carries its own launcher, libpython and runtime, and the host may instantiate
 * them in any order. In a host without Python the first FMU's launcher loads its libpython
 * (RTLD_GLOBAL) and starts it with sys.path = that FMU's runtime only. Every later launcher
 * finds Py_IsInitialized in the process and loads no libpython of its own: another FMU's
 * copy is another file, which the loader would map a second time (it matches a path to a
 * loaded library by file, not by soname), a second interpreter that was never started. The
 * later FMU's extension modules and numpy need no libpython by name (DT_NEEDED) and bind to
 * the running one. What the later FMU does need is its own runtime on sys.path: the
 * stdlib zips are each only the modules their model imports (the plant's has no pickle, and
 * no numpy is beside it). So the starting launcher marks its interpreter, sys._cable_runtime
 * = the path of its record, and a self-contained FMU that finds the mark appends its
 * stdlib.zip and path= folders (lib-dynload, site-packages) to sys.path, after the
 * starter's, under the GIL. Modules already imported stay the starter's; that is sound
 * because both runtimes must be the same Python version (else one message, and NULL). A
 * Python host (fmpy, libcosimpy) has no mark: its interpreter and sys.path stay as they are.
 */
#define RUNTIME_MARK "_cable_runtime"

/* The C-API functions that read and change sys (dlsym'd from `lib`). */
typedef struct {
    int (*GILState_Ensure)(void);
    void (*GILState_Release)(int);
    void *(*Sys_GetObject)(const char *);
    int (*Sys_SetObject)(const char *, void *);
    void *(*DecodeFSDefault)(const char *);
    const char *(*AsUTF8)(void *);
    int (*Contains)(void *, void *);
    int (*List_Append)(void *, void *);
    void (*DecRef)(void *);
    void (*Err_Clear)(void);
} SysApi;

/* NULL, or the first function `lib` lacks */
static const char *find_sys_api(void *lib, SysApi *py)
{
#define SYSAPI(field, symbol) if (!(*(void **)&py->field = dlsym(lib, symbol))) return symbol;
    SYSAPI(GILState_Ensure, "PyGILState_Ensure")
    SYSAPI(GILState_Release, "PyGILState_Release")
    SYSAPI(Sys_GetObject, "PySys_GetObject")
    SYSAPI(Sys_SetObject, "PySys_SetObject")
    SYSAPI(DecodeFSDefault, "PyUnicode_DecodeFSDefault")
    SYSAPI(AsUTF8, "PyUnicode_AsUTF8")
    SYSAPI(Contains, "PySequence_Contains")
    SYSAPI(List_Append, "PyList_Append")
    SYSAPI(DecRef, "Py_DecRef")
    SYSAPI(Err_Clear, "PyErr_Clear")
#undef SYSAPI
    return NULL;
}

/* 1 once this FMU's runtime is on the running interpreter's sys.path (it started it, or joined it) */
static int runtime_on_path;
/* where the model's modules are looked for besides its resources, for messages */
static char searched[2 * PATH_MAX + 256];

/* Mark the interpreter this launcher has just started, the GIL held: sys._cable_runtime = the record's path. */
static void mark_started(void *lib)
{
    SysApi py;
    if (find_sys_api(lib, &py)) return;
    void *file = py.DecodeFSDefault(record.file);
    if (!file || py.Sys_SetObject(RUNTIME_MARK, file) != 0) py.Err_Clear(); /* unmarked: no FMU joins it */
    if (file) py.DecRef(file);
}

/* The recorded version ("3.11.7") is the running one ("3.11.7 (main, ...)"): the same release. */
static int same_version(const char *recorded, const char *running)
{
    size_t n = strlen(recorded);
    return strncmp(recorded, running, n) == 0 && (running[n] == ' ' || running[n] == '\0');
}

/* Append the byte-string paths to sys.path where they are not on it yet (the GIL held); the
 * first that cannot be added, or NULL. */
static const char *append_to_sys_path(const SysApi *py, const char **paths, int n)
{
    void *sys_path = py->Sys_GetObject("path"); /* borrowed */
    for (int i = 0; i < n; i++) {
        void *item = sys_path ? py->DecodeFSDefault(paths[i]) : NULL;
        int there = item ? py->Contains(sys_path, item) : -1;
        if (there == 0) there = py->List_Append(sys_path, item) == 0 ? 1 : -1;
        if (item) py->DecRef(item);
        if (there < 0) {
            py->Err_Clear();
            return paths[i];
        }
    }
    return NULL;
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

#ifdef HAVE_PYCONFIG
/* The functions that start an embedded interpreter, from the libpython `lib` (dlsym only). */
typedef struct {
    void (*InitIsolatedConfig)(PyConfig *);
    PyStatus (*SetBytesString)(PyConfig *, wchar_t **, const char *);
    PyStatus (*Append)(PyWideStringList *, const wchar_t *);
    wchar_t *(*DecodeLocale)(const char *, size_t *);
    void (*RawFree)(void *);
    PyStatus (*InitializeFromConfig)(const PyConfig *);
    void (*Clear)(PyConfig *);
    int (*IsException)(PyStatus);
    PyThreadState *(*SaveThread)(void);
    PyStatus (*Error)(const char *);
} Embed;

static const char *resolve_embed(void *lib, Embed *py)
{
#define EMBED(field, symbol) if (!(*(void **)&py->field = dlsym(lib, symbol))) return symbol;
    EMBED(InitIsolatedConfig, "PyConfig_InitIsolatedConfig")
    EMBED(SetBytesString, "PyConfig_SetBytesString")
    EMBED(Append, "PyWideStringList_Append")
    EMBED(DecodeLocale, "Py_DecodeLocale")
    EMBED(RawFree, "PyMem_RawFree")
    EMBED(InitializeFromConfig, "Py_InitializeFromConfig")
    EMBED(Clear, "PyConfig_Clear")
    EMBED(IsException, "PyStatus_Exception")
    EMBED(SaveThread, "PyEval_SaveThread")
    EMBED(Error, "PyStatus_Error")
#undef EMBED
    return NULL;
}

/* Append the byte string `path` (decoded as Python decodes file names) to a search path. */
static PyStatus append_path(const Embed *py, PyWideStringList *list, const char *path)
{
    wchar_t *w = py->DecodeLocale(path, NULL);
    if (!w) return py->Error("cannot decode the path of the FMU's runtime");
    PyStatus st = py->Append(list, w);
    py->RawFree(w);
    return st;
}

/* Start the bundled interpreter in isolation, then release the GIL for the wrapper. On
 * failure, `why` holds what Python said. */
static int start_bundled(void *lib, char *why, size_t n)
{
    Embed py;
    const char *absent = resolve_embed(lib, &py);
    if (absent) {
        snprintf(why, n, "the library has no %s", absent);
        return 0;
    }
    PyConfig config;
    py.InitIsolatedConfig(&config); /* no environment variables, no user site, no argv */
    config.site_import = 0;
    config.user_site_directory = 0;
    config.install_signal_handlers = 0; /* the host owns its signals */
    config.write_bytecode = 0;          /* the FMU's folder may be read-only */
    config.pathconfig_warnings = 0;
    config.module_search_paths_set = 1; /* sys.path: the stdlib zip and extension folder only */
    char exe[PATH_MAX];
    ssize_t len = readlink("/proc/self/exe", exe, sizeof exe - 1);
    PyStatus st = py.SetBytesString(&config, &config.home, record.home); /* also pre-initialises */
    if (!py.IsException(st) && len > 0) {
        exe[len] = '\0'; /* sys.executable: the host program (else Python would search the PATH) */
        st = py.SetBytesString(&config, &config.executable, exe);
    }
    if (!py.IsException(st)) st = append_path(&py, &config.module_search_paths, record.stdlib);
    for (int i = 0; i < n_bundled_paths && !py.IsException(st); i++)
        st = append_path(&py, &config.module_search_paths, bundled_file[3 + i]);
    if (!py.IsException(st)) st = py.InitializeFromConfig(&config);
    py.Clear(&config);
    if (py.IsException(st)) {
        snprintf(why, n, "%s%s%s", st.func ? st.func : "", st.func ? ": " : "",
                 st.err_msg ? st.err_msg : "unknown error");
        return 0;
    }
    mark_started(lib); /* other self-contained FMUs add their runtimes to it */
    runtime_on_path = 1;
    snprintf(searched, sizeof searched, "its bundled standard library %s", record.stdlib);
    py.SaveThread(); /* the wrapper and the fast path take the GIL with PyGILState_Ensure */
    return 1;
}
#endif

static const char *bundled_hint(void)
{
    return "The FMU carries its own Python in binaries/linux64 (listed in resources/" RECORD_FILE
           "): extract the whole FMU again, or rebuild it with `cosim build`";
}

/* Start the FMU's own Python, from its libpython `lib` (RTLD_DEFAULT: one already in the
 * process but not started). Logs one message and returns 0 on failure; a failed start is
 * not retried (Python may be half initialised), later calls repeat its message. */
static int run_bundled(const fmi2CallbackFunctions *host, const char *name, const char *model, void *lib)
{
    static int state; /* 0 not tried, 1 running, -1 failed */
    static char why[1024];
#ifdef HAVE_PYCONFIG
    if (state == 0) state = start_bundled(lib, why, sizeof why) ? 1 : -1;
#else
    (void)lib;
    state = -1;
    snprintf(why, sizeof why, "the launcher was compiled without Python's headers");
#endif
    if (state > 0) return 1;
    say(host, name, fmi2Error, "%s cannot start its bundled Python %s (%s): %s. %s.", model,
        record.version ? record.version : "", record.libpython, why, bundled_hint());
    return 0;
}

/* The first file of a bundled runtime that is missing, or NULL. */
static const char *missing_bundled_file(void)
{
    if (!is_file(record.libpython)) return record.libpython ? record.libpython : "libpython=";
    if (!is_file(record.stdlib)) return record.stdlib ? record.stdlib : "stdlib=";
    for (int i = 0; i < n_bundled_paths; i++)
        if (access(bundled_file[3 + i], R_OK | X_OK) != 0) return bundled_file[3 + i];
    return NULL;
}

/* 1 if every file of the bundled runtime is there; else 0 after one message naming the first missing. */
static int bundled_files_present(const fmi2CallbackFunctions *host, const char *name, const char *model)
{
    const char *missing = missing_bundled_file();
    if (!missing) return 1;
    say(host, name, fmi2Error, "%s cannot start its bundled Python %s: %s is missing. %s.", model,
        record.version ? record.version : "", missing, bundled_hint());
    return 0;
}

/* A host without Python, and a self-contained FMU: load and start the FMU's Python. */
static int load_bundled(const fmi2CallbackFunctions *host, const char *name, const char *model)
{
    if (!bundled_files_present(host, name, model)) return 0;
    void *lib = dlopen(record.libpython, RTLD_NOW | RTLD_GLOBAL);
    if (!lib) {
        const char *why = dlerror();
        say(host, name, fmi2Error,
            "%s cannot start its bundled Python %s: loading %s failed (%s). The FMU needs a Linux x86-64 "
            "host with %s.",
            model, record.version ? record.version : "", record.libpython, why ? why : "unknown error",
            record.requires ? record.requires : "a recent glibc");
        return 0;
    }
    return run_bundled(host, name, model, lib);
}

/* A self-contained FMU in a process whose Python is running (`running`: its version). If another
 * FMU's launcher started it (the mark), put this FMU's runtime on its sys.path; a host's own
 * Python stays as it is. 1 when done, 0 after one message (logged without the GIL). */
static int join_running(const fmi2CallbackFunctions *host, const char *name, const char *model, const char *running)
{
    if (runtime_on_path) return 1;
    SysApi py;
    const char *absent = find_sys_api(RTLD_DEFAULT, &py);
    if (absent) {
        say(host, name, fmi2Error, "%s cannot use the Python running in this process: its libpython has no %s",
            model, absent);
        return 0;
    }
    /* who started the interpreter: the mark's record, or no mark (the host's own Python) */
    char starter[PATH_MAX + 64];
    int gil = py.GILState_Ensure();
    void *mark = py.Sys_GetObject(RUNTIME_MARK); /* borrowed */
    const char *text = mark ? py.AsUTF8(mark) : NULL;
    if (mark && !text) py.Err_Clear();
    snprintf(starter, sizeof starter, "%s", text ? text : "?");
    py.GILState_Release(gil);
    if (!mark) {
        runtime_on_path = 1; /* nothing to add to a Python host's environment, now or later */
        return 1;
    }
    if (running && record.version && !same_version(record.version, running)) {
        say(host, name, fmi2Error,
            "%s cannot share the Python that another FMU started in this process (%s): it carries Python %s, "
            "that one is %.*s; build both FMUs with the same Python", model, starter, record.version,
            (int)strcspn(running, " "), running);
        return 0;
    }
    if (!bundled_files_present(host, name, model)) return 0;
    /* its runtime after the starter's: the stdlib zip, then the path= folders */
    const char *paths[1 + MAX_PATHS];
    paths[0] = record.stdlib;
    for (int i = 0; i < n_bundled_paths; i++) paths[1 + i] = bundled_file[3 + i];
    gil = py.GILState_Ensure();
    const char *failed = append_to_sys_path(&py, paths, 1 + n_bundled_paths);
    py.GILState_Release(gil);
    if (failed) {
        say(host, name, fmi2Error, "%s cannot add %s to sys.path of the Python that another FMU started (%s)",
            model, failed, starter);
        return 0;
    }
    runtime_on_path = 1;
    snprintf(searched, sizeof searched, "the sys.path of the Python another FMU started (%s), to which it added "
             "its bundled runtime (%s and the record's path= folders)", starter, record.stdlib);
    return 1;
}

const char *launcher_searched(void)
{
    return searched[0] ? searched : "the host's sys.path";
}

/* A host without Python, and a --light FMU: load the installed Python the record names. */
static int load_installed(const fmi2CallbackFunctions *host, const char *name, const char *model)
{
    const char *missing = NULL;
    char stdlib_probe[PATH_MAX + 64];
    snprintf(stdlib_probe, sizeof stdlib_probe, "%s/encodings/__init__.py", record.stdlib ? record.stdlib : "");
    if (!record.libpython || !*record.libpython) missing = "libpython";
    else if (!is_file(record.libpython)) missing = record.libpython;
    else if (!is_file(stdlib_probe)) missing = stdlib_probe;
    if (missing && strcmp(missing, "libpython") == 0) {
        say(host, name, fmi2Error,
            "%s cannot start Python: the Python it was built with (%s, home %s) has no shared "
            "libpython, which a host without Python needs (see %s). Rebuild the FMU with a "
            "Python built with --enable-shared, or run it in a Python host (fmpy, libcosimpy).",
            model, record.version ? record.version : "?", record.home ? record.home : "?", record.file);
        return 0;
    }
    if (missing) {
        say(host, name, fmi2Error,
            "%s cannot start Python %s: %s is missing. The host process has no Python of its own, "
            "so the FMU starts the one it was built with, as recorded in %s: libpython %s, "
            "standard library %s, modules from %s. %s.",
            model, record.version ? record.version : "", missing, record.file, record.libpython,
            record.stdlib ? record.stdlib : "?", record.pythonpath, fix_hint());
        return 0;
    }
    void *py = dlopen(record.libpython, RTLD_NOW | RTLD_GLOBAL);
    if (!py || !dlsym(py, "Py_IsInitialized")) {
        const char *why = dlerror();
        say(host, name, fmi2Error,
            "%s cannot start Python %s: loading %s failed (%s). The host process has no Python "
            "of its own, so the FMU starts the one it was built with, as recorded in %s. %s.",
            model, record.version ? record.version : "", record.libpython,
            why ? why : "no Py_IsInitialized", record.file, fix_hint());
        return 0;
    }
    return 1;
}

/* Start the installed Python (--light), with the environment the record sets, and release
 * the GIL: the wrapper, which finds Python running, and the fast path take it with
 * PyGILState_Ensure. No Python signal handlers: Ctrl-C keeps the host's disposition. */
static int start_installed(const fmi2CallbackFunctions *host, const char *name, const char *model)
{
    void (*initialize)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "Py_InitializeEx");
    void *(*save_thread)(void) = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    if (!initialize || !save_thread) {
        say(host, name, fmi2Error, "%s cannot start Python: the process's libpython has no %s", model,
            initialize ? "PyEval_SaveThread" : "Py_InitializeEx");
        return 0;
    }
    initialize(0);
    mark_started(RTLD_DEFAULT);
    snprintf(searched, sizeof searched, "%s", record.pythonpath ? record.pythonpath : "");
    save_thread();
    return 1;
}

/* Make Python available and load the wrapper (launcher.h). */
void *launcher_load(const fmi2CallbackFunctions *host, const char *name, const char *resource_uri,
                    SavedEnv *env)
{
    if (!root_dir[0]) {
        /* until it is known: find the FMU's folder, where the record is */
        char from_self[PATH_MAX] = "", from_uri[PATH_MAX] = "";
        int have_self = root_from_self(from_self, sizeof from_self);
        int have_uri = root_from_uri(resource_uri, from_uri, sizeof from_uri);
        const char *found;
        if (have_self && read_record(from_self)) found = from_self;
        else if (have_uri && read_record(from_uri)) found = from_uri;
        else found = have_self ? from_self : (have_uri ? from_uri : NULL);
        if (found) snprintf(root_dir, sizeof root_dir, "%s", found);
    }
    const char *root = root_dir[0] ? root_dir : NULL;
    const char *model = record.model ? record.model : "this FMU";

    int (*is_initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!is_initialized) {
        /* a host without Python: start the FMU's own, or the one it was built with */
        if (!record.text) {
            say(host, name, fmi2Error,
                "%s cannot start Python: the host process has no Python, and the record of the Python "
                "the FMU needs is missing (looked for %s/resources/" RECORD_FILE "). "
                "Rebuild the FMU with `cosim build`.",
                model, root ? root : "<the FMU's folder, which was not found>");
            return NULL;
        }
        if (record.bundled ? !load_bundled(host, name, model) : !load_installed(host, name, model))
            return NULL;
        is_initialized = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    }
    const char *(*get_version)(void) = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
    const char *running = get_version ? get_version() : NULL;
    if (!is_initialized()) {
        /* libpython is in the process (loaded above, or by the host), not started: start it,
         * with the record's environment (--light) or isolated (bundled, if the same version) */
        if (!record.bundled) {
            if (record.text) set_python_env(env);
            if (!start_installed(host, name, model)) return NULL;
        } else if (running && record.version && !same_minor_version(record.version, running)) {
            say(host, name, fmi2Error,
                "%s cannot start its bundled Python %s: the host process already holds Python %.20s, "
                "not started", model, record.version, running);
            return NULL;
        } else if (!bundled_files_present(host, name, model) || !run_bundled(host, name, model, RTLD_DEFAULT)) {
            return NULL;
        }
    } else if (record.bundled) {
        if (!join_running(host, name, model, running)) return NULL;
    } else if (record.version) {
        if (running && !same_minor_version(record.version, running))
            say(host, name, fmi2Warning,
                "%s was built with Python %s and runs in the host's Python %.20s: its model must import "
                "there (the FMU's sources and the standard library); if it does not, rebuild the FMU "
                "with that Python",
                model, record.version, running);
    }

    static void *wrapper;
    if (wrapper) return wrapper;
    char library[PATH_MAX + 64];
    snprintf(library, sizeof library, "%s/binaries/linux64/" INNER_LIBRARY, root ? root : ".");
    void *h = dlopen(library, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        const char *why = dlerror();
        say(host, name, fmi2Error, "%s cannot load pythonfmu's wrapper %s: %s. Rebuild the FMU with `cosim build`.",
            model, library, why ? why : "unknown error");
        return NULL;
    }
    pin(h);
    wrapper = h;
    return wrapper;
}

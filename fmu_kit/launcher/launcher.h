/* The launcher's parts and what they share (see README.md):
 *
 *   record.c    the record resources/python_runtime.txt and the FMU's folder;
 *   runtime.c   starting Python: libpython and the environment, the wrapper pinned until exit;
 *   proxy.c     the generic pythonfmu proxy: every exported fmi2 function, forwarded to
 *               pythonfmu's wrapper with stricter status handling;
 *   states.c    the FMU-state functions (the launcher's own state objects);
 *   lock.c      the one lock of all launchers in the process (every FMU's copy);
 *   fastpath.c  the cable-specific fast path: the model's descriptor, fmi2SetReal /
 *               fmi2DoStep / fmi2GetReal answered in C from it, the guard against
 *               interrupts, the model's own state (de)serialisation.
 *
 * Everything here is hidden (-fvisibility=hidden): only the fmi2 functions are exported.
 */
#ifndef PLANT_FMU_LAUNCHER_H
#define PLANT_FMU_LAUNCHER_H

#include <limits.h>
#include <stdint.h>

#include "fmi2.h"
#include "log.h"

#define EXPORT __attribute__((visibility("default")))

/* Bind to the versions of the dl functions that glibc has had since 2.2.5, not the
 * GLIBC_2.34 ones, so that the launcher loads on systems older than glibc 2.34. */
__asm__(".symver dlopen,dlopen@GLIBC_2.2.5");
__asm__(".symver dlsym,dlsym@GLIBC_2.2.5");
__asm__(".symver dladdr,dladdr@GLIBC_2.2.5");
__asm__(".symver dlerror,dlerror@GLIBC_2.2.5");

#define INNER_LIBRARY "libpythonfmu-export.so"
/* every launcher's soname (-Wl,-soname): how the copies in one process find one lock (lock.c) */
#define LAUNCHER_SONAME "libcable-cosim-launcher.so.1"
#define RECORD_FILE "python_runtime.txt"

/* --- runtime.c ------------------------------------------------------------------------ */

/* What the build recorded: resources/python_runtime.txt */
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
    int bundled;          /* runtime=bundled: the FMU carries its Python (paths relative to the FMU) */
    const char *requires; /* requires=: the host's glibc and libstdc++ the bundled binaries need */
} Record;

/* The host's environment while the launcher starts Python; restored after instantiation. */
typedef struct {
    int set;
    char *home, *path; /* the host's values, or NULL */
} SavedEnv;

/* The record as read by the last launcher_load (fields NULL if there is none). */
extern Record record;
/* The extracted FMU's folder (binaries/ and resources/ live here), "" if not found. */
extern char root_dir[PATH_MAX];

/* --- record.c ------------------------------------------------------------------------- */

#define MAX_PATHS 8
/* A bundled runtime's libpython, home, stdlib and path= folders, made absolute (read_record). */
extern char bundled_file[3 + MAX_PATHS][PATH_MAX];
extern int n_bundled_paths;
/* Whether `path` is a readable file. */
int is_file(const char *path);
/* The FMU's folder: from where this library was loaded from (<root>/binaries/linux64/x.so),
 * or from fmuResourceLocation (<root>/resources, any FMI form of file URI); 0 if not found. */
int root_from_self(char *out, size_t n);
int root_from_uri(const char *uri, char *out, size_t n);
/* Read <root>/resources/python_runtime.txt into `record`: 1, or 0 if it is missing or unreadable. */
int read_record(const char *root);

/* --- runtime.c (continued) -------------------------------------------------------------- */

/* Make Python available in the process and load pythonfmu's wrapper; the caller holds
 * the launcher lock. Sets `env` if it changed the environment (undo with restore_env).
 * Returns the wrapper's dlopen handle (the same one on every call; it is pinned until
 * the process exits), or NULL after logging one message to `host`. */
void *launcher_load(const fmi2CallbackFunctions *host, const char *name, const char *resource_uri,
                    SavedEnv *env);
void restore_env(SavedEnv *saved);
/* Where the model's modules are looked for besides its resources (the bundled runtime, the
 * record's PYTHONPATH, the host's sys.path ...), for messages. */
const char *launcher_searched(void);

/* --- lock.c --------------------------------------------------------------------------- */

/* The lock of every launcher in the process (all FMUs' copies share the first loaded one's),
 * held by fmi2Instantiate and fmi2Reset: starting Python, loading the wrapper, sharing the
 * model's descriptor. Recursive. */
void launcher_lock(void);
void launcher_unlock(void);

/* --- fastpath.c ----------------------------------------------------------------------- */

/* The model's descriptor: one bytearray the model allocates and the launcher pins, laid out
 * as cable_fmu.Descriptor writes it (little-endian, every array 8-byte aligned). The
 * header's size and version fields are checked before anything else is read. */
#define DESC_MAGIC 0x314C4243u /* "CBL1" */
#define DESC_VERSION 1u
#define DESC_STEPPING 1u          /* flags: fmi2DoStep may be taken */
#define DESC_INPUTS 2u            /* flags: inputs may be set */
#define DESC_INPUT_BIT 0x80000000u /* vr table: the variable is an input (set in both buffers) */

typedef struct {
    uint32_t magic, size, version, n, n_vr, max_keys;
    uint32_t off_state, off_keys, off_phi, off_vr; /* byte offsets of the four parts */
    uint32_t interrupted; /* written by the guard: 1 interrupted before, 2 after the commit */
    uint32_t pad;
} DescHeader;

typedef struct {          /* the state block: the model replaces it in one commit */
    uint32_t commits, mode, flags, current;
    double time, tolerance;
    double z[];           /* the two buffers z = [y, v, u, d, 1], then the parameters */
} DescState;

typedef struct {          /* the raw step sizes phi is valid for */
    uint32_t n_keys, pad;
    double keys[];
} DescKeys;

typedef struct {
    uint32_t vr, where;   /* position in a buffer z, | DESC_INPUT_BIT for an input */
} DescVr;

#define SHARED_MAX_VR 1024
#define SLOT_INPUT 0x8000u

/* What the launcher keeps of a shared descriptor. */
typedef struct {
    DescHeader *head;        /* the pinned descriptor; NULL: the model shares nothing */
    DescState *state;
    const DescKeys *keys;
    const double *phi;       /* rows x width, row-major */
    int rows, width;
    uint32_t max_keys;
    void *view;              /* the Py_buffer that pins it */
    void *load_state, *dump_state; /* the model's callables (references held) */
    unsigned short slot[SHARED_MAX_VR]; /* vr -> 1 + position in z, | SLOT_INPUT; 0: not shared */
} Shared;

/* --- proxy.c -------------------------------------------------------------------------- */

#define MAGIC 0x464d5550u /* "FMUP": marks a live launcher instance */

/* One instance. */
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
    int fatal_interrupt;            /* ... because a KeyboardInterrupt reached pythonfmu */
    int lost_exception;             /* ... and pythonfmu lost the exception (fmi2Instantiate) */
    const char *call;               /* the FMI call in progress, for messages ("DoStep") */
    Shared shared;                  /* memory the model shares, if it did */
    int stepped_directly;           /* the last fmi2DoStep took the direct path ... */
    fmi2Real last_successful;       /* ... and ended here (fmi2GetRealStatus) */
} Launcher;

/* The instance being created (fmi2Instantiate, fmi2Reset hold the launcher lock meanwhile):
 * the model's constructor shares its memory from inside that call. Defined in log.c. */
extern Launcher *attaching;

/* The fast path: each returns 1 when it answered the call (fmi2OK), 0 when the call must
 * go to the wrapper. */
int fast_set_real(Launcher *L, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]);
int fast_get_real(Launcher *L, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]);
int fast_do_step(Launcher *L, fmi2Real t, fmi2Real h);

/* Around the wrapper's fmi2Instantiate / fmi2Reset: put the share function where the model's
 * constructor finds it (sys._cable_launcher); then take the function away again and, for
 * fmi2Instantiate, take the reference to the namespace of pythonfmu's entry module
 * `slave_module` (NULL: none) that the wrapper released without having taken it, whenever the
 * module is imported by then (so also at the instantiation that imported it). fast_withdraw also
 * clears an exception the wrapper came back with (it does not check every call it makes):
 * 0 none, 1 an Exception, 2 an interrupt (any other BaseException); its text in `text`. */
void fast_offer(const char *slave_module);
int fast_withdraw(char *text, size_t n);
/* The model's log queue, with a reference held (NULL if the model shares nothing), and
 * releasing such a reference: around fmi2Reset, whose wrapper releases the queue twice when
 * the new model fails. */
void *fast_hold_log_queue(Launcher *L);
void fast_drop(void *object);
/* Unpin the descriptor and drop the model's callables (fmi2FreeInstance, fmi2Reset). */
void fast_release(Launcher *L);
/* 0, or how the last call into the model was interrupted (1 before, 2 after its commit);
 * clears the note. */
int fast_interrupted(Launcher *L);
/* The model's own serialisation of a state object (1: done; 0: no model callable; -1: failed,
 * logged). fast_dump_state gives malloc'd bytes. */
int fast_dump_state(Launcher *L, void *state, char **bytes, size_t *size);
int fast_load_state(Launcher *L, const char *bytes, size_t size, void **state);

/* Raise the interrupt again for the host's Python: its SIGINT handler runs at its next
 * chance (nothing happens where Python handles no SIGINT). The host's logger must not be
 * called after it in the same FMI call: in a Python logger (fmpy) the handler's exception
 * would be printed by ctypes and dropped. */
void python_rearm_interrupt(void);

/* --- proxy.c (continued) --------------------------------------------------------------- */

/* pythonfmu's wrapper's functions, resolved once by the first fmi2Instantiate. */
#define DECLARE_POINTER(name, params, args) fmi2Status(*name) params;
typedef struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2DoStepTYPE *DoStep;
    FMI2_STATUS_FUNCTIONS(DECLARE_POINTER)
} Inner;
extern Inner inner;

/* May this call go to the wrapper (1)? Logs why not; starts the call's status bookkeeping. */
int usable(Launcher *L, const char *function);
/* The status the host sees after a call into the wrapper (the worst the model logged; an
 * interrupt raised again). */
fmi2Status finish(Launcher *L, fmi2Status s);
/* A NULL argument the call cannot do without: fmi2Error with a message. */
fmi2Status null_argument(Launcher *L, const char *argument, size_t nvr);
/* The checks before a call that pythonfmu would make on NULL arrays, or a NULL result pointer */
#define CHECK_ARRAYS if (nvr > 0 && (!vr || !value)) return null_argument(L, !vr ? "vr" : "value", nvr);
#define CHECK_RESULT if (!value) return null_argument(L, "value", 0);

#endif

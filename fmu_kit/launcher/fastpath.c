/* The cable-specific fast path (see launcher.h, README.md).
 *
 * pythonfmu costs about a microsecond per call before the model's Python runs, and the
 * model's step in plain Python some more. The model keeps its whole state in one
 * descriptor (cable_fmu.Descriptor) and hands it to the launcher while pythonfmu creates
 * it: the launcher puts a share function at sys._cable_launcher just before it calls the
 * wrapper's fmi2Instantiate or fmi2Reset, the model's constructor calls it with the
 * descriptor, and the launcher pins it (PyObject_GetBuffer) until the model goes.
 *
 * The launcher then answers the plain case of the three calls a fixed-step master makes
 * at every step, in C, with no Python at all:
 *   - fmi2SetReal of finite values for inputs while the model accepts inputs,
 *   - fmi2GetReal of inputs, positions and velocities,
 *   - fmi2DoStep while stepping, for 0 < h < inf, from the end of the previous step
 *     (within the model's time tolerance), with a step size the model has computed phi
 *     for: x+ = phi z in the loop of cable_core.step_into (compiled with
 *     -ffp-contract=off, so bit for bit the same), committed only when finite.
 * Anything else -- a NaN, a new step size, a refused mode or step -- goes through
 * pythonfmu to the model, whose checks and messages decide.
 *
 * Interrupts. The share function returns a guard, with which the model wraps each of its
 * entry points: a BaseException that is not an Exception (KeyboardInterrupt, SystemExit)
 * raised during the call is caught in C -- also one raised by the call's very first
 * bytecode, which no Python try can catch -- and noted in the descriptor, 1 if the call
 * had not yet committed (it then had no effect), 2 if it had. The proxy turns that into
 * fmi2Error "interrupted" and raises the interrupt again for the host's Python. The
 * C step runs no Python, so no interrupt can fall into it.
 *
 * Every Python C-API function is found with dlsym: the launcher must load (RTLD_NOW) in
 * hosts without Python, and the Py_INCREF/DECREF macros would tie it to one ABI.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>

#include "launcher.h"
#include "log.h"

/* --- the Python C API, found in the process ------------------------------------------- */

typedef void PyObject;
typedef ssize_t Py_ssize_t;

typedef struct { /* Py_buffer (stable since Python 3.3) */
    void *buf;
    PyObject *obj;
    Py_ssize_t len, itemsize;
    int readonly, ndim;
    char *format;
    Py_ssize_t *shape, *strides, *suboffsets;
    void *internal;
} PyBuffer;

typedef struct { /* PyMethodDef */
    const char *ml_name;
    void *ml_meth;
    int ml_flags;
    const char *ml_doc;
} PyMethodDefC;

#define PY_METH_VARARGS 0x0001
#define PY_METH_KEYWORDS 0x0002
#define PY_BUF_WRITABLE 0x0001

static struct {
    int (*IsInitialized)(void);
    int (*GILState_Ensure)(void);
    void (*GILState_Release)(int);
    int (*GetBuffer)(PyObject *, PyBuffer *, int);
    void (*ReleaseBuffer)(PyBuffer *);
    PyObject *(*CFunction_NewEx)(PyMethodDefC *, PyObject *, PyObject *);
    int (*Sys_SetObject)(const char *, PyObject *);
    PyObject *(*Call)(PyObject *, PyObject *, PyObject *);
    PyObject *(*CallOneArg)(PyObject *, const char *, ...); /* PyObject_CallFunction */
    Py_ssize_t (*Tuple_Size)(PyObject *);
    PyObject *(*Tuple_GetItem)(PyObject *, Py_ssize_t);
    PyObject *(*Tuple_Pack)(Py_ssize_t, ...);
    PyObject *(*List_New)(Py_ssize_t);
    int (*List_SetItem)(PyObject *, Py_ssize_t, PyObject *);
    Py_ssize_t (*Object_Size)(PyObject *);
    void (*IncRef)(PyObject *);
    void (*DecRef)(PyObject *);
    int (*Err_ExceptionMatches)(PyObject *);
    PyObject *(*Err_Occurred)(void);
    void (*Err_Clear)(void);
    void (*Err_Fetch)(PyObject **, PyObject **, PyObject **);
    void (*Err_SetString)(PyObject *, const char *);
    int (*Err_SetInterruptEx)(int); /* Python >= 3.10 */
    void (*Err_SetInterrupt)(void);
    PyObject *(*Object_Str)(PyObject *);
    const char *(*Unicode_AsUTF8)(PyObject *);
    PyObject *(*Bytes_FromStringAndSize)(const char *, Py_ssize_t);
    int (*Bytes_AsStringAndSize)(PyObject *, char **, Py_ssize_t *);
    char *(*ByteArray_AsString)(PyObject *);
    int (*Callable_Check)(PyObject *);
    PyObject *(*Unicode_FromString)(const char *);
    PyObject *(*Import_GetModule)(PyObject *);
    PyObject *(*Object_GetAttrString)(PyObject *, const char *);
    PyObject *None, *True;
    PyObject **Exc_Exception, **Exc_TypeError;
    int ready; /* 1 found, -1 not found */
} py;

static int find_python_api(void)
{
    if (py.ready) return py.ready > 0;
    int ok = 1;
#define FIND(field, symbol) ok &= (*(void **)&py.field = dlsym(RTLD_DEFAULT, symbol)) != NULL;
    FIND(IsInitialized, "Py_IsInitialized")
    FIND(GILState_Ensure, "PyGILState_Ensure")
    FIND(GILState_Release, "PyGILState_Release")
    FIND(GetBuffer, "PyObject_GetBuffer")
    FIND(ReleaseBuffer, "PyBuffer_Release")
    FIND(CFunction_NewEx, "PyCFunction_NewEx")
    FIND(Sys_SetObject, "PySys_SetObject")
    FIND(Call, "PyObject_Call")
    FIND(CallOneArg, "PyObject_CallFunction")
    FIND(Tuple_Size, "PyTuple_Size")
    FIND(Tuple_GetItem, "PyTuple_GetItem")
    FIND(Tuple_Pack, "PyTuple_Pack")
    FIND(List_New, "PyList_New")
    FIND(List_SetItem, "PyList_SetItem")
    FIND(Object_Size, "PyObject_Size")
    FIND(IncRef, "Py_IncRef")
    FIND(DecRef, "Py_DecRef")
    FIND(Err_ExceptionMatches, "PyErr_ExceptionMatches")
    FIND(Err_Occurred, "PyErr_Occurred")
    FIND(Err_Clear, "PyErr_Clear")
    FIND(Err_Fetch, "PyErr_Fetch")
    FIND(Err_SetString, "PyErr_SetString")
    FIND(Err_SetInterrupt, "PyErr_SetInterrupt")
    FIND(Object_Str, "PyObject_Str")
    FIND(Unicode_AsUTF8, "PyUnicode_AsUTF8")
    FIND(Bytes_FromStringAndSize, "PyBytes_FromStringAndSize")
    FIND(Bytes_AsStringAndSize, "PyBytes_AsStringAndSize")
    FIND(ByteArray_AsString, "PyByteArray_AsString")
    FIND(Callable_Check, "PyCallable_Check")
    FIND(Unicode_FromString, "PyUnicode_FromString")
    FIND(Import_GetModule, "PyImport_GetModule")
    FIND(Object_GetAttrString, "PyObject_GetAttrString")
    FIND(None, "_Py_NoneStruct")
    FIND(True, "_Py_TrueStruct")
    FIND(Exc_Exception, "PyExc_Exception")
    FIND(Exc_TypeError, "PyExc_TypeError")
#undef FIND
    *(void **)&py.Err_SetInterruptEx = dlsym(RTLD_DEFAULT, "PyErr_SetInterruptEx");
    py.ready = ok ? 1 : -1;
    return ok;
}

/* Python in the process (dlsym'd): 1 if it is there and initialised. */
static int python_ready(void)
{
    return find_python_api() && py.IsInitialized();
}

void python_rearm_interrupt(void)
{
    if (!find_python_api()) return;
    if (py.Err_SetInterruptEx) py.Err_SetInterruptEx(SIGINT);
    else py.Err_SetInterrupt();
}

/* The text of the pending exception, which is cleared, into out. */
static void exception_text(char *out, size_t n)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.Err_Fetch(&type, &value, &tb);
    PyObject *text = value ? py.Object_Str(value) : NULL;
    const char *utf8 = text ? py.Unicode_AsUTF8(text) : NULL;
    snprintf(out, n, "%s", utf8 ? utf8 : "unknown error");
    py.Err_Clear();
    PyObject *refs[] = {text, type, value, tb};
    for (size_t i = 0; i < sizeof refs / sizeof *refs; i++)
        if (refs[i]) py.DecRef(refs[i]);
}

/* --- the guard: interrupts never leave the model half-changed or unnoticed -------------- */

/* self = (method, fallback, per_item, committed, descriptor): call the method; on an
 * interrupt, note it in the descriptor and return what pythonfmu then reads as the call's
 * result: `committed` if the method had committed its change (the call took effect), else
 * the fallback (a list of it per value reference when per_item). */
static PyObject *guarded_call(PyObject *self, PyObject *args, PyObject *kwargs)
{
    PyObject *method = py.Tuple_GetItem(self, 0), *fallback = py.Tuple_GetItem(self, 1);
    int per_item = py.Tuple_GetItem(self, 2) == py.True;
    DescHeader *h = (DescHeader *)py.ByteArray_AsString(py.Tuple_GetItem(self, 4));
    DescState *st = (DescState *)((unsigned char *)h + h->off_state);
    uint32_t before = st->commits;
    PyObject *r = py.Call(method, args, kwargs);
    if (r || py.Err_ExceptionMatches(*py.Exc_Exception)) return r; /* an Exception: pythonfmu says fatal */
    py.Err_Clear();
    h->interrupted = st->commits != before ? 2 : 1;
    if (h->interrupted == 2) fallback = py.Tuple_GetItem(self, 3);
    if (!per_item || h->interrupted == 2) {
        py.IncRef(fallback);
        return fallback;
    }
    PyObject *first = py.Tuple_Size(args) > 0 ? py.Tuple_GetItem(args, 0) : NULL;
    Py_ssize_t n = first ? py.Object_Size(first) : 0;
    PyObject *list = py.List_New(n < 0 ? 0 : n);
    for (Py_ssize_t i = 0; list && i < n; i++) {
        py.IncRef(fallback);
        py.List_SetItem(list, i, fallback);
    }
    if (n < 0) py.Err_Clear();
    return list;
}

static PyMethodDefC guarded_def = {"guarded", (void *)guarded_call, PY_METH_VARARGS | PY_METH_KEYWORDS,
                                   "an entry point of the model, guarded against interrupts by the launcher"};

/* guard(method, fallback, per_item, committed) -> the guarded method; self is the descriptor */
static PyObject *make_guard(PyObject *descriptor, PyObject *args)
{
    if (py.Tuple_Size(args) != 4 || !py.Callable_Check(py.Tuple_GetItem(args, 0))) {
        py.Err_SetString(*py.Exc_TypeError, "guard(method, fallback, per_item, committed) takes a callable and "
                                            "three values");
        return NULL;
    }
    PyObject *self = py.Tuple_Pack(5, py.Tuple_GetItem(args, 0), py.Tuple_GetItem(args, 1),
                                   py.Tuple_GetItem(args, 2), py.Tuple_GetItem(args, 3), descriptor);
    if (!self) return NULL;
    PyObject *f = py.CFunction_NewEx(&guarded_def, self, NULL);
    py.DecRef(self);
    return f;
}

static PyMethodDefC guard_def = {"guard", (void *)make_guard, PY_METH_VARARGS,
                                 "guard(method, fallback, per_item, committed): method, with interrupts caught"};

/* --- sharing the descriptor ---------------------------------------------------------------- */

static int aligned_inside(uint32_t offset, size_t length, uint32_t size)
{
    return offset % 8 == 0 && offset <= size && length <= size - offset;
}

/* Why the descriptor of `len` bytes at p cannot be used, or NULL. */
static const char *descriptor_problem(const unsigned char *p, size_t len)
{
    const DescHeader *h = (const DescHeader *)p;
    if (len < sizeof *h || h->magic != DESC_MAGIC) return "not a cable descriptor (magic)";
    if (h->version != DESC_VERSION) return "descriptor version differs from the launcher's";
    if (h->size != len || len > (1u << 30)) return "descriptor size field does not match its length";
    if (h->n < 1 || h->n > 4096 || h->max_keys > 1024 || h->n_vr > SHARED_MAX_VR) return "descriptor counts out of range";
    size_t w = 3 * (size_t)h->n + 2, m = 2 * (size_t)h->n;
    if (!aligned_inside(h->off_state, sizeof(DescState) + 16 * w, h->size) || h->off_state < sizeof *h ||
        !aligned_inside(h->off_keys, sizeof(DescKeys) + 8 * (size_t)h->max_keys, h->size) ||
        h->off_keys < h->off_state + sizeof(DescState) + 16 * w ||
        !aligned_inside(h->off_phi, 8 * m * w, h->size) || h->off_phi < h->off_keys + sizeof(DescKeys) ||
        !aligned_inside(h->off_vr, sizeof(DescVr) * (size_t)h->n_vr, h->size) || h->off_vr < h->off_phi + 8 * m * w)
        return "descriptor parts overlap or lie outside it";
    const DescVr *vrs = (const DescVr *)(p + h->off_vr);
    for (uint32_t k = 0; k < h->n_vr; k++)
        if (vrs[k].vr >= SHARED_MAX_VR || (vrs[k].where & ~DESC_INPUT_BIT) >= w - 1)
            return "descriptor value-reference table out of range";
    return NULL;
}

/* sys._cable_launcher(descriptor, load_state, dump_state) -> guard: called by the model's
 * constructor inside fmi2Instantiate / fmi2Reset, for the instance being created. */
static PyObject *share(PyObject *self, PyObject *args)
{
    (void)self;
    Launcher *L = attaching;
    if (!L || L->magic != MAGIC || py.Tuple_Size(args) != 3) {
        py.Err_SetString(*py.Exc_TypeError, "_cable_launcher(descriptor, load_state, dump_state): no instance "
                                            "is being created, or wrong arguments");
        return NULL;
    }
    PyObject *descriptor = py.Tuple_GetItem(args, 0);
    PyBuffer *view = calloc(1, sizeof *view);
    if (!view || py.GetBuffer(descriptor, view, PY_BUF_WRITABLE) != 0) {
        free(view);
        return NULL;
    }
    const char *problem = descriptor_problem(view->buf, (size_t)view->len);
    if (problem) {
        py.ReleaseBuffer(view);
        free(view);
        py.Err_SetString(*py.Exc_TypeError, problem);
        return NULL;
    }
    fast_release(L); /* a model that shares twice keeps the second descriptor */
    Shared *S = &L->shared;
    unsigned char *p = view->buf;
    S->head = (DescHeader *)p;
    S->state = (DescState *)(p + S->head->off_state);
    S->keys = (const DescKeys *)(p + S->head->off_keys);
    S->phi = (const double *)(p + S->head->off_phi);
    S->rows = 2 * (int)S->head->n;
    S->width = 3 * (int)S->head->n + 2;
    S->max_keys = S->head->max_keys;
    memset(S->slot, 0, sizeof S->slot);
    const DescVr *vrs = (const DescVr *)(p + S->head->off_vr);
    for (uint32_t k = 0; k < S->head->n_vr; k++)
        S->slot[vrs[k].vr] = (unsigned short)((1 + (vrs[k].where & ~DESC_INPUT_BIT)) |
                                              (vrs[k].where & DESC_INPUT_BIT ? SLOT_INPUT : 0));
    for (int k = 1; k <= 2; k++) py.IncRef(py.Tuple_GetItem(args, k));
    S->load_state = py.Tuple_GetItem(args, 1);
    S->dump_state = py.Tuple_GetItem(args, 2);
    S->view = view;
    return py.CFunction_NewEx(&guard_def, descriptor, NULL);
}

static PyMethodDefC share_def = {"_cable_launcher", (void *)share, PY_METH_VARARGS,
                                 "share the cable model's descriptor with the FMU's launcher"};

/* the entry module of the fmi2Instantiate in progress (fast_offer to fast_withdraw, the launcher lock held) */
static const char *offered_module;

void fast_offer(const char *slave_module)
{
    if (!python_ready()) return;
    int gil = py.GILState_Ensure();
    PyObject *f = py.CFunction_NewEx(&share_def, NULL, NULL);
    if (!f || py.Sys_SetObject(share_def.ml_name, f) != 0) py.Err_Clear();
    if (f) py.DecRef(f);
    offered_module = slave_module; /* fast_withdraw pays for the wrapper's release of its namespace */
    py.GILState_Release(gil);
}

/* pythonfmu's wrapper releases a reference to the entry module's namespace that it never took,
 * once per fmi2Instantiate that imported the module (cable_slave.py): take one for it, never
 * released. Taken after the wrapper's call, so that the first instantiation, which imports the
 * module, is paid for too; a reference held by the module itself (cable_slave.py's _held) is
 * released with the module and pays for nothing. The GIL held, no exception pending. */
static void pay_for_namespace(const char *slave_module)
{
    PyObject *name = slave_module && *slave_module ? py.Unicode_FromString(slave_module) : NULL;
    PyObject *module = name ? py.Import_GetModule(name) : NULL; /* NULL: the import failed, nothing released */
    if (module) {
        PyObject *held = py.Object_GetAttrString(module, "__dict__"); /* the reference pythonfmu released */
        (void)held;
        py.DecRef(module);
    }
    if (name) py.DecRef(name);
    py.Err_Clear();
}

int fast_withdraw(char *text, size_t n)
{
    if (!python_ready()) return 0;
    int gil = py.GILState_Ensure(), pending = 0;
    /* pythonfmu does not check every call it makes: an exception it left set is taken here */
    if (py.Err_Occurred()) {
        pending = py.Err_ExceptionMatches(*py.Exc_Exception) ? 1 : 2;
        exception_text(text, n);
    }
    if (py.Sys_SetObject(share_def.ml_name, NULL) != 0) py.Err_Clear();
    pay_for_namespace(offered_module);
    offered_module = NULL;
    py.GILState_Release(gil);
    return pending;
}

void *fast_hold_log_queue(Launcher *L)
{
    Shared *S = &L->shared;
    if (!S->load_state || !python_ready()) return NULL;
    int gil = py.GILState_Ensure();
    PyObject *model = py.Object_GetAttrString(S->load_state, "__self__");
    PyObject *queue = model ? py.Object_GetAttrString(model, "log_queue") : NULL;
    if (!queue) py.Err_Clear();
    if (model) py.DecRef(model);
    py.GILState_Release(gil);
    return queue;
}

void fast_drop(void *object)
{
    if (!object || !python_ready()) return;
    int gil = py.GILState_Ensure();
    py.DecRef(object);
    py.GILState_Release(gil);
}

void fast_release(Launcher *L)
{
    Shared *S = &L->shared;
    if (!S->head) return;
    PyBuffer *view = S->view;
    void *refs[] = {S->load_state, S->dump_state};
    memset(S, 0, sizeof *S);
    if (!python_ready()) return; /* the interpreter is gone: so is what it held */
    int gil = py.GILState_Ensure();
    py.ReleaseBuffer(view);
    for (int k = 0; k < 2; k++)
        if (refs[k]) py.DecRef(refs[k]);
    py.GILState_Release(gil);
    free(view);
}

int fast_interrupted(Launcher *L)
{
    DescHeader *h = L->shared.head;
    if (!h || !h->interrupted) return 0;
    int how = (int)h->interrupted;
    h->interrupted = 0;
    return how;
}

/* Call one of the model's callables with one argument: its result, or NULL after logging
 * why (an interrupt is raised again for the host). */
static PyObject *call_model(Launcher *L, PyObject *callable, PyObject *arg, const char *what)
{
    PyObject *r = py.CallOneArg(callable, "(O)", arg);
    if (r) return r;
    if (py.Err_ExceptionMatches(*py.Exc_Exception)) {
        char text[1024];
        exception_text(text, sizeof text);
        say(&L->host, L->name, fmi2Error, "fmi2%s: the model's %s failed: %s", L->call, what, text);
    } else {
        py.Err_Clear();
        say(&L->host, L->name, fmi2Error, "fmi2%s: interrupted; the call had no effect", L->call);
        /* after the message: raised before it, the interrupt would go off in a Python logger,
         * whose exception ctypes prints and drops */
        python_rearm_interrupt();
    }
    return NULL;
}

int fast_dump_state(Launcher *L, void *state, char **bytes, size_t *size)
{
    Shared *S = &L->shared;
    if (!S->head || !S->dump_state || !python_ready()) return 0;
    int gil = py.GILState_Ensure(), done = -1;
    PyObject *r = call_model(L, S->dump_state, state, "serialisation");
    char *data;
    Py_ssize_t n;
    if (r && py.Bytes_AsStringAndSize(r, &data, &n) == 0 && (*bytes = malloc(n ? (size_t)n : 1))) {
        memcpy(*bytes, data, (size_t)n);
        *size = (size_t)n;
        done = 1;
    } else if (r) {
        py.Err_Clear();
        say(&L->host, L->name, fmi2Error, "fmi2%s: the model's serialisation gave no bytes", L->call);
    }
    if (r) py.DecRef(r);
    py.GILState_Release(gil);
    return done;
}

int fast_load_state(Launcher *L, const char *bytes, size_t size, void **state)
{
    Shared *S = &L->shared;
    if (!S->head || !S->load_state || !python_ready()) return 0;
    int gil = py.GILState_Ensure(), done = -1;
    PyObject *data = py.Bytes_FromStringAndSize(bytes, (Py_ssize_t)size);
    PyObject *r = data ? call_model(L, S->load_state, data, "state check") : NULL;
    /* (problem, state): problem is None, or why the bytes are not a state of this FMU */
    PyObject *problem = r && py.Tuple_Size(r) == 2 ? py.Tuple_GetItem(r, 0) : NULL;
    if (r && !problem) {
        py.Err_Clear();
        say(&L->host, L->name, fmi2Error, "fmi2%s: the model's state check gave no (problem, state)", L->call);
    } else if (problem && problem != py.None) {
        PyObject *text = py.Object_Str(problem);
        const char *utf8 = text ? py.Unicode_AsUTF8(text) : NULL;
        say(&L->host, L->name, fmi2Error, "fmi2%s: %s", L->call, utf8 ? utf8 : "not a state of this FMU");
        if (text) py.DecRef(text);
        else py.Err_Clear();
    } else if (problem) {
        *state = py.Tuple_GetItem(r, 1);
        py.IncRef(*state);
        done = 1;
    }
    if (r) py.DecRef(r);
    if (data) py.DecRef(data);
    py.GILState_Release(gil);
    return done;
}

/* --- the three calls ---------------------------------------------------------------------- */

static inline int slot_of(const Shared *S, fmi2ValueReference vr)
{
    return vr < SHARED_MAX_VR ? S->slot[vr] : 0;
}

int fast_set_real(Launcher *L, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Shared *S = &L->shared;
    if (!S->head || !(S->state->flags & DESC_INPUTS)) return 0;
    for (size_t i = 0; i < nvr; i++)
        if (!(slot_of(S, vr[i]) & SLOT_INPUT) || !isfinite(value[i])) return 0;
    double *z = S->state->z;
    for (size_t i = 0; i < nvr; i++) {
        int at = (slot_of(S, vr[i]) & ~SLOT_INPUT) - 1;
        z[at] = z[S->width + at] = value[i]; /* both buffers: whichever is current holds it */
    }
    return 1;
}

int fast_get_real(Launcher *L, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Shared *S = &L->shared;
    if (!S->head) return 0;
    for (size_t i = 0; i < nvr; i++)
        if (!slot_of(S, vr[i])) return 0;
    const double *z = S->state->z + (S->state->current ? S->width : 0);
    for (size_t i = 0; i < nvr; i++) value[i] = z[(slot_of(S, vr[i]) & ~SLOT_INPUT) - 1];
    return 1;
}

int fast_do_step(Launcher *L, fmi2Real t, fmi2Real h)
{
    Shared *S = &L->shared;
    if (!S->head) return 0;
    DescState *st = S->state;
    /* the acceptance rule of the model's do_step: stepping, 0 < h < inf, t continues the last step */
    double scale = fabs(st->time) > 1.0 ? fabs(st->time) : 1.0;
    if (!(st->flags & DESC_STEPPING) || !(h > 0.0 && h < INFINITY) || !(fabs(t - st->time) <= st->tolerance * scale))
        return 0;
    /* phi must be the model's for this raw h */
    uint32_t k = 0, n_keys = S->keys->n_keys < S->max_keys ? S->keys->n_keys : S->max_keys;
    while (k < n_keys && S->keys->keys[k] != h) k++;
    if (k == n_keys) return 0;
    /* x+ = phi z into the other buffer, each row summed in the order of cable_core.step_into,
     * out_i = (..((phi_i0 z_0 + phi_i1 z_1) + phi_i2 z_2) ..) + phi_i,w-1 z_w-1; four rows at a
     * time, so that four sums run side by side (a last block short of rows repeats the last
     * row and drops the copies) */
    const int w = S->width, m = S->rows, cur = st->current ? 1 : 0;
    const double *restrict z = st->z + cur * w;
    double *restrict out = st->z + (1 - cur) * w;
    int finite = 1;
    for (int i = 0; i < m; i += 4) {
        const double *r[4];
        for (int k = 0; k < 4; k++) r[k] = S->phi + (size_t)(i + k < m ? i + k : m - 1) * w;
        double a0 = r[0][0] * z[0], a1 = r[1][0] * z[0], a2 = r[2][0] * z[0], a3 = r[3][0] * z[0];
        for (int j = 1; j < w; j++) {
            const double zj = z[j];
            a0 += r[0][j] * zj;
            a1 += r[1][j] * zj;
            a2 += r[2][j] * zj;
            a3 += r[3][j] * zj;
        }
        const double a[4] = {a0, a1, a2, a3};
        for (int k = 0; k < 4 && i + k < m; k++) {
            out[i + k] = a[k];
            finite &= isfinite(a[k]);
        }
    }
    if (!finite) return 0; /* nothing committed: the model refuses the step and says why */
    /* commit: the new buffer and the time together, as the model's commit does */
    st->time = t + h;
    st->current = 1 - cur;
    st->commits++;
    L->stepped_directly = 1;
    L->last_successful = t + h;
    return 1;
}

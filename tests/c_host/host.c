/* A minimal FMI 2.0 co-simulation host, for tests/test_launcher.py.
 *
 *   host FMU_DIR MODEL_ID GUID VR_U VR_Y1,VR_Y2,... SCENARIO [STEPS]
 *
 * dlopens FMU_DIR/binaries/linux64/MODEL_ID.so (an extracted FMU) and runs SCENARIO:
 *   run      instantiate, setup, initialise, hold u = 0.5 over STEPS steps of 1e-3 s
 *            (printing "t y1 y2 ..." after each step with %.17g), terminate, free
 *   errors   the statuses of refused calls: u = NaN, doStep before initialisation,
 *            a wrong communication point, a NULL instance; then one good step and a
 *            second instance
 *   probe    for the probe FMU of test_launcher.py, whose input VR_U selects what its doStep does (0 step,
 *            1 log an OK message, 2 log a warning, 3 raise): logging on/off and categories,
 *            then fmi2Fatal and calls on the dead instance
 *   missing  only instantiate (for an FMU whose Python is missing)
 *   bench    ns per call through the launcher and straight into pythonfmu's wrapper
 * Log messages are printed as "LOG <status> <category>: <message>", call results as
 * "<what> <status>". The exit code is 0 unless the host itself failed.
 * Self-contained on purpose: it shares no code with the launcher it tests.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2LastSuccessfulTime = 2 } fmi2StatusKind;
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
    fmi2Status (*DoStep)(fmi2Component, double, double, int);
    fmi2Status (*GetRealStatus)(fmi2Component, fmi2StatusKind, double *);
    fmi2Status (*SetDebugLogging)(fmi2Component, int, size_t, const char *const *);
} Api;

static void logger(void *env, const char *name, fmi2Status status, const char *category, const char *message, ...)
{
    (void)env;
    (void)name;
    va_list ap;
    va_start(ap, message);
    printf("LOG %d %s: ", (int)status, category ? category : "(null)");
    vprintf(message, ap);
    printf("\n");
    va_end(ap);
}

static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static int load_api(void *h, Api *api)
{
#define GET(fn) if (!(*(void **)&api->fn = dlsym(h, "fmi2" #fn))) { printf("missing fmi2" #fn "\n"); return 0; }
    GET(Instantiate) GET(FreeInstance) GET(SetupExperiment) GET(EnterInitializationMode)
    GET(ExitInitializationMode) GET(Terminate) GET(SetReal) GET(GetReal) GET(DoStep) GET(GetRealStatus)
    GET(SetDebugLogging)
    return 1;
}

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static fmi2Component start(const Api *api, const char *guid, const char *uri)
{
    fmi2Component c = api->Instantiate("plant", 1, guid, uri, &callbacks, 0, 0);
    if (!c) return NULL;
    printf("setupExperiment %d\n", api->SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0));
    printf("enterInitializationMode %d\n", api->EnterInitializationMode(c));
    printf("exitInitializationMode %d\n", api->ExitInitializationMode(c));
    return c;
}

/* us per closed-loop step (set u, step, get y) and ns per fmi2GetRealStatus, for one instance */
static void bench(const Api *api, fmi2Component c, fmi2ValueReference vr_u, const fmi2ValueReference *vr_y,
                  size_t ny, double *t, double *step_us, double *call_ns)
{
    double y[64], u = 0.5, h = 1e-3, value;
    int steps = 2000, calls = 2000000;
    double t0 = now();
    for (int i = 0; i < steps; i++) {
        api->SetReal(c, &vr_u, 1, &u);
        api->DoStep(c, *t, h, 1);
        api->GetReal(c, vr_y, ny, y);
        *t += h;
    }
    double t1 = now();
    for (int i = 0; i < calls; i++) api->GetRealStatus(c, fmi2LastSuccessfulTime, &value);
    double t2 = now();
    *step_us = 1e6 * (t1 - t0) / steps;
    *call_ns = 1e9 * (t2 - t1) / calls;
}

int main(int argc, char **argv)
{
    if (argc < 7) {
        fprintf(stderr, "usage: %s FMU_DIR MODEL_ID GUID VR_U VR_Y1,VR_Y2,... SCENARIO [STEPS]\n", argv[0]);
        return 2;
    }
    const char *dir = argv[1], *model = argv[2], *guid = argv[3], *scenario = argv[6];
    fmi2ValueReference vr_u = (fmi2ValueReference)strtoul(argv[4], NULL, 10), vr_y[64];
    size_t ny = 0;
    for (char *p = argv[5]; *p && ny < 64; p++) {
        vr_y[ny++] = (fmi2ValueReference)strtoul(p, &p, 10);
        if (!*p) break;
    }
    int steps = argc > 7 ? atoi(argv[7]) : 2000;
    char path[4096], uri[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    setvbuf(stdout, NULL, _IOLBF, 0);

    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        printf("dlopen failed: %s\n", dlerror());
        return 1;
    }
    Api api;
    if (!load_api(h, &api)) return 1;

    if (strcmp(scenario, "missing") == 0) {
        fmi2Component c = api.Instantiate("plant", 1, guid, uri, &callbacks, 0, 0);
        printf("instantiate %s\n", c ? "ok" : "NULL");
        if (c) api.FreeInstance(c);
        return 0;
    }
    fmi2Component c;
    if (strcmp(scenario, "errors") == 0) {
        c = api.Instantiate("plant", 1, guid, uri, &callbacks, 0, 0);
        if (!c) return printf("instantiate NULL\n"), 1;
        double nan = NAN;
        printf("setReal_nan %d\n", api.SetReal(c, &vr_u, 1, &nan));
        printf("doStep_before_init %d\n", api.DoStep(c, 0.0, 1e-3, 1));
        printf("setupExperiment %d\n", api.SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0));
        printf("enterInitializationMode %d\n", api.EnterInitializationMode(c));
        printf("exitInitializationMode %d\n", api.ExitInitializationMode(c));
        printf("doStep_bad_point %d\n", api.DoStep(c, 0.5, 1e-3, 1));
        printf("doStep_null %d\n", api.DoStep(NULL, 0.0, 1e-3, 1));
        printf("doStep_ok %d\n", api.DoStep(c, 0.0, 1e-3, 1));
        printf("terminate %d\n", api.Terminate(c));
        /* a second instance, in the interpreter the first one started */
        fmi2Component c2 = start(&api, guid, uri);
        printf("second_instance %d\n", c2 != NULL);
        if (c2) api.FreeInstance(c2);
        api.FreeInstance(c);
        api.FreeInstance(NULL);
        printf("freed\n");
        return 0;
    }
    if (!(c = start(&api, guid, uri))) return printf("instantiate NULL\n"), 1;
    if (strcmp(scenario, "run") == 0) {
        double u = 0.5, y[64], hstep = 1e-3;
        /* the launcher restores the host's environment after starting Python */
        printf("python_env_left %d\n", getenv("PYTHONHOME") != NULL || getenv("PYTHONPATH") != NULL);
        printf("setReal %d\n", api.SetReal(c, &vr_u, 1, &u));
        for (int i = 0; i < steps; i++) {
            fmi2Status s = api.DoStep(c, i * hstep, hstep, 1);
            if (s != fmi2OK) return printf("doStep %d at step %d\n", s, i), 1;
            if (api.GetReal(c, vr_y, ny, y) != fmi2OK) return printf("getReal failed\n"), 1;
            printf("%.17g", (i + 1) * hstep);
            for (size_t k = 0; k < ny; k++) printf(" %.17g", y[k]);
            printf("\n");
        }
        printf("terminate %d\n", api.Terminate(c));
    } else if (strcmp(scenario, "probe") == 0) {
        double t = 0.0, hstep = 1e-3, y;
        const char *warnings[] = {"logStatusWarning"};
#define PROBE(what, mode)                                                  \
        do {                                                               \
            double m = (mode);                                             \
            api.SetReal(c, &vr_u, 1, &m);                                  \
            printf(what " %d\n", api.DoStep(c, t, hstep, 1));              \
            t += hstep;                                                    \
        } while (0)
        PROBE("step_info_logging_off", 1);
        PROBE("step_warning", 2);
        printf("setDebugLogging_all %d\n", api.SetDebugLogging(c, 1, 0, NULL));
        PROBE("step_info_logging_on", 1);
        printf("setDebugLogging_warnings %d\n", api.SetDebugLogging(c, 1, 1, warnings));
        PROBE("step_info_filtered", 1);
        PROBE("step_warning_filtered", 2);
        PROBE("doStep_raises", 3);
        printf("doStep_dead %d\n", api.DoStep(c, t, hstep, 1));
        printf("getReal_dead %d\n", api.GetReal(c, vr_y, 1, &y));
    } else if (strcmp(scenario, "bench") == 0) {
        /* the same calls straight into pythonfmu's wrapper, which the launcher loaded */
        snprintf(path, sizeof path, "%s/binaries/linux64/libpythonfmu-export.so", dir);
        void *hi = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NOLOAD);
        Api direct;
        if (!hi || !load_api(hi, &direct)) return printf("wrapper not loaded\n"), 1;
        fmi2Component ci = start(&direct, guid, uri);
        if (!ci) return printf("instantiate (direct) NULL\n"), 1;
        /* alternate, after one warm-up round each; keep the best of five */
        double t_l = 0, t_d = 0, best[4] = {1e30, 1e30, 1e30, 1e30}, s, n;
        for (int round = 0; round < 6; round++) {
            bench(&api, c, vr_u, vr_y, ny, &t_l, &s, &n);
            if (round && s < best[0]) best[0] = s;
            if (round && n < best[1]) best[1] = n;
            bench(&direct, ci, vr_u, vr_y, ny, &t_d, &s, &n);
            if (round && s < best[2]) best[2] = s;
            if (round && n < best[3]) best[3] = n;
        }
        printf("bench launcher step_us %.3f call_ns %.2f\n", best[0], best[1]);
        printf("bench direct step_us %.3f call_ns %.2f\n", best[2], best[3]);
        direct.FreeInstance(ci);
    } else {
        printf("unknown scenario %s\n", scenario);
        return 2;
    }
    api.FreeInstance(c);
    printf("freed\n");
    return 0;
}

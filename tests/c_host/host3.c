/* A minimal FMI 3.0 co-simulation host, for tests/test_fmi3.py and benchmarks (the FMI 3.0 FMU).
 *
 *   host3 FMU_DIR MODEL_ID TOKEN VR_U VR_Y N_Y SCENARIO [ARGS...]
 *
 * dlopens FMU_DIR/binaries/x86_64-linux/MODEL_ID.so (an extracted FMU) and runs SCENARIO:
 *   run      instantiate, initialise, hold u = 0.5 over STEPS (ARGS[0], default 2000) steps of
 *            1e-3 s, printing "t y[0] y[1] ..." (the N_Y values of the array VR_Y, %.17g) after each
 *   errors   the statuses of calls the FMU must refuse (u = NaN, a step before initialisation, a
 *            wrong communication point, NULL arguments, a NULL instance, Event Mode, n set outside
 *            Configuration Mode or to another size), each printed "<what> <status>"
 *   states   a state round trip in this process: 500 steps, get and serialise the state, 500 more
 *            (recorded), deserialise and set it, the same 500 again: "same <1|0>" (bit for bit)
 *   compare  ns per step (fmi3SetFloat64(u) + fmi3DoStep + fmi3GetFloat64(y)) of this FMU and of a
 *            second FMI 3.0 FMU, in one run: ARGS = DIR2 MODEL_ID2 TOKEN2 VR_U2 VR_Y2 N_Y2 (best of rounds);
 *            VR_U may be VR:N, an input array of N values (each set to the held u)
 * Log messages are printed as "LOG <status> <category>: <message>". The exit code is 0 unless the
 * host itself failed. Self-contained on purpose: it shares no code with the launcher it tests.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi3Functions.h"

typedef struct {
    void *dll;
    fmi3InstantiateCoSimulationTYPE *Instantiate;
    fmi3FreeInstanceTYPE *FreeInstance;
    fmi3EnterInitializationModeTYPE *EnterInitializationMode;
    fmi3ExitInitializationModeTYPE *ExitInitializationMode;
    fmi3EnterEventModeTYPE *EnterEventMode;
    fmi3EnterConfigurationModeTYPE *EnterConfigurationMode;
    fmi3ExitConfigurationModeTYPE *ExitConfigurationMode;
    fmi3TerminateTYPE *Terminate;
    fmi3SetFloat64TYPE *SetFloat64;
    fmi3GetFloat64TYPE *GetFloat64;
    fmi3SetUInt64TYPE *SetUInt64;
    fmi3DoStepTYPE *DoStep;
    fmi3GetFMUStateTYPE *GetFMUState;
    fmi3SetFMUStateTYPE *SetFMUState;
    fmi3FreeFMUStateTYPE *FreeFMUState;
    fmi3SerializedFMUStateSizeTYPE *SerializedFMUStateSize;
    fmi3SerializeFMUStateTYPE *SerializeFMUState;
    fmi3DeserializeFMUStateTYPE *DeserializeFMUState;
    char resources[4096];
    const char *token;
    fmi3ValueReference vr_u, vr_y;
    size_t n_u, n_y;
} Fmu;

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    printf("LOG %d %s: %s\n", (int)status, category ? category : "", message ? message : "");
}

static int load(Fmu *f, const char *dir, const char *model, const char *token, const char *vr_u, const char *vr_y,
                const char *n_y)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/x86_64-linux/%s.so", dir, model);
    f->dll = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->dll) {
        printf("dlopen failed: %s\n", dlerror());
        return 0;
    }
    int ok = 1;
#define BIND(field, name) ok &= (*(void **)&f->field = dlsym(f->dll, name)) != NULL;
    BIND(Instantiate, "fmi3InstantiateCoSimulation")
    BIND(FreeInstance, "fmi3FreeInstance")
    BIND(EnterInitializationMode, "fmi3EnterInitializationMode")
    BIND(ExitInitializationMode, "fmi3ExitInitializationMode")
    BIND(EnterEventMode, "fmi3EnterEventMode")
    BIND(EnterConfigurationMode, "fmi3EnterConfigurationMode")
    BIND(ExitConfigurationMode, "fmi3ExitConfigurationMode")
    BIND(Terminate, "fmi3Terminate")
    BIND(SetFloat64, "fmi3SetFloat64")
    BIND(GetFloat64, "fmi3GetFloat64")
    BIND(SetUInt64, "fmi3SetUInt64")
    BIND(DoStep, "fmi3DoStep")
    BIND(GetFMUState, "fmi3GetFMUState")
    BIND(SetFMUState, "fmi3SetFMUState")
    BIND(FreeFMUState, "fmi3FreeFMUState")
    BIND(SerializedFMUStateSize, "fmi3SerializedFMUStateSize")
    BIND(SerializeFMUState, "fmi3SerializeFMUState")
    BIND(DeserializeFMUState, "fmi3DeserializeFMUState")
    if (!ok) {
        printf("missing fmi3 function\n");
        return 0;
    }
    snprintf(f->resources, sizeof f->resources, "%s/resources/", dir);
    f->token = token;
    f->vr_u = (fmi3ValueReference)atoi(vr_u);
    f->n_u = strchr(vr_u, ':') ? (size_t)atoi(strchr(vr_u, ':') + 1) : 1; /* VR_U:N_U for an input array */
    f->vr_y = (fmi3ValueReference)atoi(vr_y);
    f->n_y = (size_t)atoi(n_y);
    return 1;
}

static fmi3Instance instantiate(Fmu *f, const char *name)
{
    return f->Instantiate(name, f->token, f->resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                          logger, NULL);
}

static fmi3Instance started(Fmu *f, const char *name)
{
    fmi3Instance c = instantiate(f, name);
    if (!c) return NULL;
    if (f->EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) > fmi3Warning ||
        f->ExitInitializationMode(c) > fmi3Warning)
        return NULL;
    return c;
}

/* one step of a fixed-step master: u, the step, y */
static fmi3Status step(Fmu *f, fmi3Instance c, double t, double h, double u, double *y)
{
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    double us[64];
    for (size_t k = 0; k < f->n_u && k < 64; k++) us[k] = u;
    fmi3Status s = f->SetFloat64(c, &f->vr_u, 1, us, f->n_u);
    if (s <= fmi3Warning) s = f->DoStep(c, t, h, fmi3True, &event, &terminate, &early, &last);
    if (s <= fmi3Warning) s = f->GetFloat64(c, &f->vr_y, 1, y, f->n_y);
    return s;
}

static int run(Fmu *f, int steps)
{
    fmi3Instance c = started(f, "plant");
    if (!c) return 1;
    double y[4096];
    for (int i = 0; i < steps; i++) {
        if (step(f, c, i * 1e-3, 1e-3, 0.5, y) > fmi3Warning) {
            printf("step %d failed\n", i);
            return 1;
        }
        printf("%.17g", (i + 1) * 1e-3);
        for (size_t k = 0; k < f->n_y; k++) printf(" %.17g", y[k]);
        printf("\n");
    }
    printf("Terminate %d\n", (int)f->Terminate(c));
    f->FreeInstance(c);
    return 0;
}

static int errors(Fmu *f)
{
    fmi3Boolean e, t, r;
    fmi3Float64 last, y[4096], nan = NAN, u = 0.5;
    fmi3UInt64 n = f->n_y + 1;
    fmi3ValueReference vr_n = 1;
    fmi3Instance c = instantiate(f, "plant");
    if (!c) return 1;
    printf("DoStepBeforeInit %d\n", (int)f->DoStep(c, 0.0, 1e-3, fmi3True, &e, &t, &r, &last));
    printf("SetSizeOutsideConfiguration %d\n", (int)f->SetUInt64(c, &vr_n, 1, &n, 1));
    printf("EnterConfigurationMode %d\n", (int)f->EnterConfigurationMode(c));
    printf("SetOtherSize %d\n", (int)f->SetUInt64(c, &vr_n, 1, &n, 1));
    n = f->n_y;
    printf("SetSameSize %d\n", (int)f->SetUInt64(c, &vr_n, 1, &n, 1));
    printf("InitInConfiguration %d\n", (int)f->EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    printf("ExitConfigurationMode %d\n", (int)f->ExitConfigurationMode(c));
    printf("ExitInitBeforeEnter %d\n", (int)f->ExitInitializationMode(c));
    printf("EnterInit %d\n", (int)f->EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    printf("ExitInit %d\n", (int)f->ExitInitializationMode(c));
    printf("EnterEventMode %d\n", (int)f->EnterEventMode(c));
    printf("SetNaN %d\n", (int)f->SetFloat64(c, &f->vr_u, 1, &nan, 1));
    printf("SetNullValues %d\n", (int)f->SetFloat64(c, &f->vr_u, 1, NULL, 1));
    printf("GetNullRefs %d\n", (int)f->GetFloat64(c, NULL, 1, y, f->n_y));
    printf("GetWrongCount %d\n", (int)f->GetFloat64(c, &f->vr_y, 1, y, f->n_y + 1));
    printf("DoStepNullOutput %d\n", (int)f->DoStep(c, 0.0, 1e-3, fmi3True, NULL, &t, &r, &last));
    printf("DoStepWrongTime %d\n", (int)f->DoStep(c, 0.5, 1e-3, fmi3True, &e, &t, &r, &last));
    printf("DoStepNegative %d\n", (int)f->DoStep(c, 0.0, -1e-3, fmi3True, &e, &t, &r, &last));
    printf("NullInstance %d\n", (int)f->DoStep(NULL, 0.0, 1e-3, fmi3True, &e, &t, &r, &last));
    printf("GoodStep %d\n", (int)step(f, c, 0.0, 1e-3, u, y));
    printf("Terminate %d\n", (int)f->Terminate(c));
    printf("DoStepAfterTerminate %d\n", (int)f->DoStep(c, 1e-3, 1e-3, fmi3True, &e, &t, &r, &last));
    f->FreeInstance(c);
    return 0;
}

static int states(Fmu *f)
{
    fmi3Instance c = started(f, "plant");
    if (!c) return 1;
    static double first[500][64], again[500][64];
    double y[64];
    if (f->n_y > 64) return 1;
    for (int i = 0; i < 500; i++) step(f, c, i * 1e-3, 1e-3, 0.5 + 0.001 * i, y);
    fmi3FMUState s = NULL, back = NULL;
    size_t size = 0;
    printf("GetFMUState %d\n", (int)f->GetFMUState(c, &s));
    printf("SerializedFMUStateSize %d\n", (int)f->SerializedFMUStateSize(c, s, &size));
    fmi3Byte *bytes = malloc(size);
    printf("SerializeFMUState %d\n", (int)f->SerializeFMUState(c, s, bytes, size));
    for (int i = 500; i < 1000; i++) step(f, c, i * 1e-3, 1e-3, 1.5 - 0.002 * i, first[i - 500]);
    printf("DeserializeFMUState %d\n", (int)f->DeserializeFMUState(c, bytes, size, &back));
    printf("SetFMUState %d\n", (int)f->SetFMUState(c, back));
    for (int i = 500; i < 1000; i++) step(f, c, i * 1e-3, 1e-3, 1.5 - 0.002 * i, again[i - 500]);
    printf("same %d\n", memcmp(first, again, sizeof first) == 0);
    printf("FreeFMUState %d\n", (int)f->FreeFMUState(c, &s));
    printf("freed_is_null %d\n", s == NULL);
    f->FreeFMUState(c, &back);
    free(bytes);
    f->FreeInstance(c);
    return 0;
}

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/* best ns per step over rounds of `steps` steps */
static double per_step(Fmu *f, fmi3Instance c, double *t, int steps)
{
    double y[4096], best = 1e30;
    for (int round = 0; round < 31; round++) {
        double t0 = now();
        for (int i = 0; i < steps; i++, *t += 1e-3) step(f, c, *t, 1e-3, 0.5, y);
        double ns = (now() - t0) * 1e9 / steps;
        if (ns < best) best = ns;
    }
    return best;
}

static int compare(Fmu *f, char **args)
{
    Fmu g;
    if (!load(&g, args[0], args[1], args[2], args[3], args[4], args[5])) return 1;
    fmi3Instance a = started(f, "plant"), b = started(&g, "other");
    if (!a || !b) return 1;
    double ta = 0.0, tb = 0.0;
    per_step(f, a, &ta, 2000); /* warm-up: the first step of a step size goes to the model */
    per_step(&g, b, &tb, 2000);
    double ns_a = per_step(f, a, &ta, 20000), ns_b = per_step(&g, b, &tb, 20000);
    printf("ns_per_step %.2f %.2f\n", ns_a, ns_b);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc < 8) {
        fprintf(stderr, "usage: host3 FMU_DIR MODEL_ID TOKEN VR_U VR_Y N_Y SCENARIO [ARGS...]\n");
        return 2;
    }
    Fmu f;
    if (!load(&f, argv[1], argv[2], argv[3], argv[4], argv[5], argv[6])) return 1;
    const char *scenario = argv[7];
    int rc;
    if (strcmp(scenario, "run") == 0) rc = run(&f, argc > 8 ? atoi(argv[8]) : 2000);
    else if (strcmp(scenario, "errors") == 0) rc = errors(&f);
    else if (strcmp(scenario, "states") == 0) rc = states(&f);
    else if (strcmp(scenario, "compare") == 0 && argc >= 14) rc = compare(&f, argv + 8);
    else {
        printf("unknown scenario %s\n", scenario);
        rc = 2;
    }
    fflush(stdout);
    return rc;
}

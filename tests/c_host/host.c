/* A minimal FMI 2.0 co-simulation host, for tests/test_launcher.py and tests/test_fmu_standard.py.
 *
 *   host [--uri FORM] FMU_DIR MODEL_ID GUID VR_U VR_Y1,VR_Y2,... SCENARIO [ARGS...]
 *
 * dlopens FMU_DIR/binaries/linux64/MODEL_ID.so (an extracted FMU) and runs SCENARIO:
 *   run      instantiate, setup, initialise, hold u = 0.5 over STEPS (ARGS[0], default 2000)
 *            steps of 1e-3 s (printing "t y1 y2 ..." after each step with %.17g), terminate, free
 *   free     the same, setting no input (VR_U is not used): an FMU that runs a closed loop of its own
 *   errors   the statuses of refused calls: u = NaN, doStep before initialisation,
 *            a wrong communication point, a NULL instance; then one good step and a
 *            second instance
 *   probe    for the probe FMU of test_launcher.py, whose input VR_U selects what its doStep does (0 step,
 *            1 log an OK message, 2 log a warning, 3 raise): logging on/off and categories,
 *            then fmi2Fatal and calls on the dead instance
 *   missing  only instantiate (for an FMU whose Python is missing)
 *   nulls    every getter and setter with a NULL array and nvr = 1 (and NULLs with nvr = 0), the
 *            status inquiries and the state functions with NULL pointers; then one good step
 *   states   get, size, serialise (the bytes go to ARGS[0]), free (is the pointer NULL after?),
 *            then fmi2DeSerializeFMUstate of each file ARGS[1..] and, if accepted, fmi2SetFMUstate
 *   bench    ns per call through the launcher and straight into pythonfmu's wrapper
 *   compare  us per step (fmi2SetReal + fmi2DoStep + fmi2GetReal) of this FMU and, in the same
 *            run, of a second FMU: ARGS = DIR2 MODEL_ID2 GUID2 VR_U2 VR_Y2 (best of rounds)
 *   loop     this FMU and a second one in one closed loop, as a fixed-step Jacobi master runs
 *            them: ARGS = DIR2 MODEL_ID2 GUID2 VR_IN2 VR_OUT2 STEPS; here VR_U is a list too
 *            (this FMU's inputs) and VR_Y its outputs. This FMU is instantiated and initialised
 *            first, then the second; then, after moving outputs to inputs (VR_Y -> VR_IN2,
 *            VR_OUT2 -> VR_U), each step of 1e-3 s steps both and prints "t out... out2...";
 *            before the steps, "libpython PATH" for each libpython file mapped into the process
 * --uri FORM gives fmuResourceLocation as "three" file:///path (default), "one" file:/path or
 * "localhost" file://localhost/path, the path %-escaped (RFC 3986: all but unreserved and '/').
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

#include "fmi_host.h"

/* fmuResourceLocation of FMU_DIR/resources in the form asked for, %-escaped */
static void resource_uri(const char *dir, const char *form, char *out, size_t n)
{
    char path[4096], escaped[3 * 4096];
    snprintf(path, sizeof path, "%s/resources", dir);
    size_t k = 0;
    for (const unsigned char *p = (const unsigned char *)path; *p && k + 4 < sizeof escaped; p++) {
        if ((*p >= 'a' && *p <= 'z') || (*p >= 'A' && *p <= 'Z') || (*p >= '0' && *p <= '9') || strchr("-._~/", *p))
            escaped[k++] = (char)*p;
        else
            k += (size_t)sprintf(escaped + k, "%%%02X", *p);
    }
    escaped[k] = '\0';
    const char *prefix = strcmp(form, "one") == 0 ? "file:" : strcmp(form, "localhost") == 0 ? "file://localhost"
                                                                                             : "file://";
    snprintf(out, n, "%s%s", prefix, escaped);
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
/* time `steps` fixed steps (and `calls` status inquiries); returns how many calls were not fmi2OK,
 * so that a refused step is never timed as a fast one */
static int bench(const Api *api, fmi2Component c, fmi2ValueReference vr_u, const fmi2ValueReference *vr_y,
                 size_t ny, double *t, double *step_us, double *call_ns)
{
    double y[64], u = 0.5, h = 1e-3, value;
    int steps = 20000, calls = 2000000, bad = 0;
    double t0 = now();
    for (int i = 0; i < steps; i++) {
        bad += api->SetReal(c, &vr_u, 1, &u) != fmi2OK;
        bad += api->DoStep(c, *t, h, 1) != fmi2OK;
        bad += api->GetReal(c, vr_y, ny, y) != fmi2OK;
        *t += h;
    }
    double t1 = now();
    for (int i = 0; call_ns && i < calls; i++) api->GetRealStatus(c, fmi2LastSuccessfulTime, &value);
    double t2 = now();
    *step_us = 1e6 * (t1 - t0) / steps;
    if (call_ns) *call_ns = 1e9 * (t2 - t1) / calls;
    return bad;
}

/* every getter and setter with a NULL array, the inquiries and state functions with NULL pointers */
static void nulls(const Api *api, fmi2Component c, fmi2ValueReference vr_u)
{
    double r = 0.5;
    int i = 0;
    const char *s = "";
    fmi2ValueReference vr = vr_u;
#define BOTH(what, call_vr, call_value)                         \
    printf(what "_null_vr %d\n", call_vr);                      \
    printf(what "_null_value %d\n", call_value);
    BOTH("getReal", api->GetReal(c, NULL, 1, &r), api->GetReal(c, &vr, 1, NULL))
    BOTH("setReal", api->SetReal(c, NULL, 1, &r), api->SetReal(c, &vr, 1, NULL))
    BOTH("getInteger", api->GetInteger(c, NULL, 1, &i), api->GetInteger(c, &vr, 1, NULL))
    BOTH("setInteger", api->SetInteger(c, NULL, 1, &i), api->SetInteger(c, &vr, 1, NULL))
    BOTH("getBoolean", api->GetBoolean(c, NULL, 1, &i), api->GetBoolean(c, &vr, 1, NULL))
    BOTH("setBoolean", api->SetBoolean(c, NULL, 1, &i), api->SetBoolean(c, &vr, 1, NULL))
    BOTH("getString", api->GetString(c, NULL, 1, &s), api->GetString(c, &vr, 1, NULL))
    BOTH("setString", api->SetString(c, NULL, 1, &s), api->SetString(c, &vr, 1, NULL))
    printf("getReal_empty %d\n", api->GetReal(c, NULL, 0, NULL));
    printf("setReal_empty %d\n", api->SetReal(c, NULL, 0, NULL));
    printf("getStatus_null %d\n", api->GetStatus(c, fmi2DoStepStatus, NULL));
    printf("getRealStatus_null %d\n", api->GetRealStatus(c, fmi2LastSuccessfulTime, NULL));
    printf("getIntegerStatus_null %d\n", api->GetIntegerStatus(c, fmi2DoStepStatus, NULL));
    printf("getBooleanStatus_null %d\n", api->GetBooleanStatus(c, fmi2Terminated, NULL));
    printf("getStringStatus_null %d\n", api->GetStringStatus(c, fmi2PendingStatus, NULL));
    fmi2FMUstate state = NULL, bogus = (fmi2FMUstate)&r;
    size_t size = 0;
    char bytes[16];
    printf("getFMUstate_null %d\n", api->GetFMUstate(c, NULL));
    printf("getFMUstate_ok %d\n", api->GetFMUstate(c, &state));
    printf("serializedFMUstateSize_null %d\n", api->SerializedFMUstateSize(c, state, NULL));
    printf("serializedFMUstateSize_null_state %d\n", api->SerializedFMUstateSize(c, NULL, &size));
    printf("serializeFMUstate_null %d\n", api->SerializeFMUstate(c, state, NULL, 100000));
    printf("serializeFMUstate_short %d\n", api->SerializeFMUstate(c, state, bytes, sizeof bytes));
    printf("deSerializeFMUstate_null_bytes %d\n", api->DeSerializeFMUstate(c, NULL, 10, &state));
    printf("deSerializeFMUstate_null_state %d\n", api->DeSerializeFMUstate(c, "{}", 2, NULL));
    printf("setFMUstate_null %d\n", api->SetFMUstate(c, NULL));
    printf("setFMUstate_bogus %d\n", api->SetFMUstate(c, bogus));
    printf("freeFMUstate_bogus %d\n", api->FreeFMUstate(c, &bogus));
    printf("freeFMUstate_null %d\n", api->FreeFMUstate(c, NULL));
    printf("freeFMUstate_ok %d\n", api->FreeFMUstate(c, &state));
    printf("doStep_after %d\n", api->DoStep(c, 0.0, 1e-3, 1));
}

static char *read_file(const char *path, size_t *size)
{
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *data = malloc(n > 0 ? (size_t)n : 1);
    *size = data ? fread(data, 1, (size_t)n, f) : 0;
    fclose(f);
    return data;
}

/* state calls: a round trip through bytes, then each file of bytes offered to the FMU */
static int states(const Api *api, fmi2Component c, fmi2ValueReference vr_u, int argc, char **argv)
{
    double u = 0.5;
    api->SetReal(c, &vr_u, 1, &u);
    printf("doStep %d\n", api->DoStep(c, 0.0, 1e-3, 1));
    fmi2FMUstate state = NULL;
    size_t size = 0;
    printf("getFMUstate %d\n", api->GetFMUstate(c, &state));
    printf("serializedFMUstateSize %d\n", api->SerializedFMUstateSize(c, state, &size));
    char *bytes = malloc(size ? size : 1);
    printf("serializeFMUstate %d\n", api->SerializeFMUstate(c, state, bytes, size));
    if (argc > 0) {
        FILE *f = fopen(argv[0], "wb");
        if (!f || fwrite(bytes, 1, size, f) != size) return printf("cannot write %s\n", argv[0]), 1;
        fclose(f);
    }
    free(bytes);
    printf("freeFMUstate %d\n", api->FreeFMUstate(c, &state));
    printf("free_sets_null %d\n", state == NULL);
    for (int k = 1; k < argc; k++) {
        size_t n = 0;
        char *data = read_file(argv[k], &n);
        if (!data) return printf("cannot read %s\n", argv[k]), 1;
        fmi2FMUstate got = NULL;
        fmi2Status s = api->DeSerializeFMUstate(c, data, n, &got);
        printf("deserialize_%d %d\n", k, s);
        if (s <= fmi2Warning) {
            printf("set_%d %d\n", k, api->SetFMUstate(c, got));
            printf("free_%d %d\n", k, api->FreeFMUstate(c, &got));
        }
        free(data);
    }
    printf("doStep_after %d\n", api->DoStep(c, 1e-3, 1e-3, 1));
    return 0;
}

static void *open_fmu(const char *dir, const char *model, Api *api)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        printf("dlopen failed: %s\n", dlerror());
        return NULL;
    }
    return load_api(h, api) ? h : NULL;
}

/* us per step of this FMU and of a second one, alternating rounds in one process */
static int compare(const Api *api, fmi2Component c, fmi2ValueReference vr_u, const fmi2ValueReference *vr_y,
                   size_t ny, char **argv)
{
    const char *dir2 = argv[0], *model2 = argv[1], *guid2 = argv[2];
    fmi2ValueReference vr_u2 = (fmi2ValueReference)strtoul(argv[3], NULL, 10), vr_y2[64];
    size_t ny2 = parse_vrs(argv[4], vr_y2, 64);
    Api other;
    char uri2[3 * 4096 + 32];
    resource_uri(dir2, "three", uri2, sizeof uri2);
    if (!open_fmu(dir2, model2, &other)) return 1;
    fmi2Component c2 = start(&other, guid2, uri2);
    if (!c2) return printf("instantiate (second FMU) NULL\n"), 1;
    double t1 = 0, t2 = 0, best1 = 1e30, best2 = 1e30, s;
    int bad1 = 0, bad2 = 0;
    /* many short rounds after a warm-up one, alternating: the best of each is its unloaded cost */
    for (int round = 0; round < 32; round++) {
        bad1 += bench(api, c, vr_u, vr_y, ny, &t1, &s, NULL);
        if (round && s < best1) best1 = s;
        bad2 += bench(&other, c2, vr_u2, vr_y2, ny2, &t2, &s, NULL);
        if (round && s < best2) best2 = s;
    }
    if (bad1 || bad2) return printf("compare: %d and %d calls were not fmi2OK\n", bad1, bad2), 1;
    printf("compare ours_step_us %.4f theirs_step_us %.4f\n", best1, best2);
    other.FreeInstance(c2);
    return 0;
}

/* print "libpython PATH" for each libpython file mapped into this process (/proc/self/maps) */
static void mapped_libpythons(void)
{
    char line[8192], seen[8][4096];
    int n_seen = 0;
    FILE *maps = fopen("/proc/self/maps", "r");
    while (maps && fgets(line, sizeof line, maps)) {
        char *path = strchr(line, '/'), *lib = path ? strstr(path, "/libpython") : NULL;
        if (!lib || lib[10] < '0' || lib[10] > '9') continue; /* libpython3.11.so.1.0, not libpythonfmu */
        path[strcspn(path, "\n")] = '\0';
        int known = 0;
        for (int i = 0; i < n_seen; i++) known |= strcmp(seen[i], path) == 0;
        if (known || n_seen == 8) continue;
        snprintf(seen[n_seen++], sizeof seen[0], "%s", path);
        printf("libpython %s\n", path);
    }
    if (maps) fclose(maps);
}

/* move the outputs `from` of one instance to the inputs `to` of another (n values) */
static int pass(const Api *a, fmi2Component ca, const fmi2ValueReference *from, const Api *b, fmi2Component cb,
                const fmi2ValueReference *to, size_t n, double *buffer)
{
    return a->GetReal(ca, from, n, buffer) == fmi2OK && b->SetReal(cb, to, n, buffer) == fmi2OK;
}

/* this FMU (c, already initialised) and a second one in a closed loop: outputs to inputs, then both step */
static int loop(const Api *api, fmi2Component c, const char *vr_in_text, const fmi2ValueReference *vr_out,
                size_t n_out, char **argv)
{
    fmi2ValueReference vr_in[64], vr_in2[64], vr_out2[64];
    size_t n_in = parse_vrs(vr_in_text, vr_in, 64), n_in2 = parse_vrs(argv[3], vr_in2, 64);
    size_t n_out2 = parse_vrs(argv[4], vr_out2, 64);
    int steps = atoi(argv[5]);
    if (n_out != n_in2 || n_out2 != n_in) return printf("loop: %zu outputs to %zu inputs, %zu to %zu\n", n_out,
                                                        n_in2, n_out2, n_in), 2;
    Api other;
    char uri2[3 * 4096 + 32];
    resource_uri(argv[0], "three", uri2, sizeof uri2);
    if (!open_fmu(argv[0], argv[1], &other)) return 1;
    fmi2Component c2 = start(&other, argv[2], uri2);
    if (!c2) return printf("instantiate (second FMU) NULL\n"), 1;
    mapped_libpythons();
    double h = 1e-3, out[64], out2[64];
    for (int i = 0; i < steps; i++) {
        if (!pass(api, c, vr_out, &other, c2, vr_in2, n_out, out) || !pass(&other, c2, vr_out2, api, c, vr_in, n_in, out2))
            return printf("loop: moving values failed before step %d\n", i), 1;
        fmi2Status s1 = api->DoStep(c, i * h, h, 1), s2 = other.DoStep(c2, i * h, h, 1);
        if (s1 != fmi2OK || s2 != fmi2OK) return printf("doStep %d %d at step %d\n", s1, s2, i), 1;
        if (api->GetReal(c, vr_out, n_out, out) != fmi2OK || other.GetReal(c2, vr_out2, n_out2, out2) != fmi2OK)
            return printf("getReal failed\n"), 1;
        printf("%.17g", (i + 1) * h);
        for (size_t k = 0; k < n_out; k++) printf(" %.17g", out[k]);
        for (size_t k = 0; k < n_out2; k++) printf(" %.17g", out2[k]);
        printf("\n");
    }
    printf("terminate %d\n", api->Terminate(c));
    printf("terminate2 %d\n", other.Terminate(c2));
    other.FreeInstance(c2);
    return 0;
}

int main(int argc, char **argv)
{
    const char *form = "three";
    if (argc > 2 && strcmp(argv[1], "--uri") == 0) {
        form = argv[2];
        argv += 2;
        argc -= 2;
    }
    if (argc < 7) {
        fprintf(stderr, "usage: %s [--uri FORM] FMU_DIR MODEL_ID GUID VR_U VR_Y1,VR_Y2,... SCENARIO [ARGS...]\n",
                argv[0]);
        return 2;
    }
    const char *dir = argv[1], *model = argv[2], *guid = argv[3], *scenario = argv[6];
    fmi2ValueReference vr_u = (fmi2ValueReference)strtoul(argv[4], NULL, 10), vr_y[64];
    size_t ny = parse_vrs(argv[5], vr_y, 64);
    int steps = argc > 7 ? atoi(argv[7]) : 2000;
    char path[4096], uri[3 * 4096 + 32];
    resource_uri(dir, form, uri, sizeof uri);
    setvbuf(stdout, NULL, _IOLBF, 0);

    Api api;
    if (!open_fmu(dir, model, &api)) return 1;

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
    if (strcmp(scenario, "run") == 0 || strcmp(scenario, "free") == 0) {
        double u = 0.5, y[64], hstep = 1e-3;
        /* the launcher restores the host's environment after starting Python */
        printf("python_env_left %d\n", getenv("PYTHONHOME") != NULL || getenv("PYTHONPATH") != NULL);
        if (strcmp(scenario, "run") == 0) printf("setReal %d\n", api.SetReal(c, &vr_u, 1, &u));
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
    } else if (strcmp(scenario, "nulls") == 0) {
        nulls(&api, c, vr_u);
    } else if (strcmp(scenario, "states") == 0) {
        if (states(&api, c, vr_u, argc - 7, argv + 7)) return 1;
    } else if (strcmp(scenario, "compare") == 0) {
        if (argc < 12) return printf("compare needs DIR2 MODEL_ID2 GUID2 VR_U2 VR_Y2\n"), 2;
        if (compare(&api, c, vr_u, vr_y, ny, argv + 7)) return 1;
    } else if (strcmp(scenario, "loop") == 0) {
        if (argc < 13) return printf("loop needs DIR2 MODEL_ID2 GUID2 VR_IN2 VR_OUT2 STEPS\n"), 2;
        if (loop(&api, c, argv[4], vr_y, ny, argv + 7)) return 1;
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
        int bad = 0;
        for (int round = 0; round < 6; round++) {
            bad += bench(&api, c, vr_u, vr_y, ny, &t_l, &s, &n);
            if (round && s < best[0]) best[0] = s;
            if (round && n < best[1]) best[1] = n;
            bad += bench(&direct, ci, vr_u, vr_y, ny, &t_d, &s, &n);
            if (round && s < best[2]) best[2] = s;
            if (round && n < best[3]) best[3] = n;
        }
        if (bad) return printf("bench: %d calls were not fmi2OK\n", bad), 1;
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

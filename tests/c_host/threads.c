/* An FMI 2.0 co-simulation host that steps several instances of one FMU from several
 * threads, as libcosim's thread pool and parallel masters do: for tests/test_threads.py and
 * benchmarks/run.py.
 *
 *   threads FMU_DIR MODEL_ID GUID VR_IN1,VR_IN2,... VR_OUT1,VR_OUT2,... SCENARIO [ARGS...]
 *
 * dlopens FMU_DIR/binaries/linux64/MODEL_ID.so (an extracted FMU) and runs SCENARIO:
 *   run INSTANCES THREADS STEPS MODE [concurrent]
 *            INSTANCES instances; thread t owns a block of them (with 2 threads and 4 instances,
 *            0-1 and 2-3, so that neighbours in memory are one thread's); at each step
 *            it sets every input of each of its instances (input j of instance k at step s:
 *            0.5 + 0.25 k + 0.01 j + 1e-4 s), steps it and gets every output. MODE "fast"
 *            steps by h = 1e-3; "python" alternates 1e-3 and 2e-3, so that every fmi2DoStep
 *            misses the launcher's alias table and runs in the model's Python. The instances
 *            are instantiated and initialised first, one after another by the main thread; with
 *            "concurrent", each thread instantiates its own after a barrier, at the same instant.
 *            Prints "instance K steps S hash H" per instance: H is the FNV-1a hash of the bytes of
 *            every output got, in order, so that equal hashes mean bit-identical trajectories.
 *   pair DIR2 MODEL_ID2 GUID2 VR_IN2 VR_OUT2 STEPS [concurrent]
 *            one instance of this FMU (instance 0) and one of a second FMU (instance 1) on two
 *            threads, as "run" steps them by h = 1e-3; with "concurrent" the two threads
 *            instantiate them at the same instant (for two self-contained FMUs, the first
 *            instantiation in a host without Python starts Python)
 *   bench INSTANCES STEPS DIR2 MODEL_ID2 GUID2 VR_IN2 VR_OUT2
 *            wall time of STEPS steps of INSTANCES instances (set + step + get each), stepped by
 *            1 thread and by 2 threads, for this FMU and, in the same run, a second one (with as
 *            many more steps as make its rounds as long as this FMU's); rounds alternate and the
 *            best of each is kept. Prints
 *            "bench ours_1 US ours_2 US theirs_1 US theirs_2 US" (us per step of all instances).
 * Log messages are printed as "LOG <status> <category>: <message>". Exit code 0 unless a call
 * failed or the host itself did. Self-contained on purpose: it shares no code with the launcher.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi_host.h"

#define MAX_VR 64
#define MAX_INSTANCES 64

typedef struct {
    const Api *api;
    const char *guid, *uri;
    fmi2ValueReference in[MAX_VR], out[MAX_VR];
    size_t n_in, n_out;
} Fmu;

/* One instance and what its thread has seen; aligned so that two threads never share a cache line. */
typedef struct __attribute__((aligned(128))) {
    const Fmu *fmu;
    fmi2Component c;
    int k, steps_done, bad, record; /* record: hash the outputs (not when timing) */
    double t;
    uint64_t hash;
} Instance;

static int open_fmu(const char *dir, const char *model, const char *guid, const char *in, const char *out, Api *api,
                    Fmu *fmu, char *uri, size_t n)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) return printf("dlopen failed: %s\n", dlerror()), 0;
    if (!load_api(h, api)) return 0;
    snprintf(uri, n, "file://%s/resources", dir);
    fmu->api = api;
    fmu->guid = guid;
    fmu->uri = uri;
    fmu->n_in = parse_vrs(in, fmu->in, MAX_VR);
    fmu->n_out = parse_vrs(out, fmu->out, MAX_VR);
    return 1;
}

/* instantiate and initialise; 0 (after a message) on failure */
static int start(Instance *I)
{
    const Api *api = I->fmu->api;
    char name[32];
    snprintf(name, sizeof name, "i%d", I->k);
    I->c = api->Instantiate(name, 1, I->fmu->guid, I->fmu->uri, &callbacks, 0, 0);
    if (!I->c) return printf("instantiate %d NULL\n", I->k), 0;
    if (api->SetupExperiment(I->c, 0, 0.0, 0.0, 0, 0.0) != fmi2OK || api->EnterInitializationMode(I->c) != fmi2OK ||
        api->ExitInitializationMode(I->c) != fmi2OK)
        return printf("initialise %d failed\n", I->k), 0;
    I->hash = 1469598103934665603ull;
    I->t = 0.0;
    return 1;
}

/* one step of one instance: set its inputs, step, get its outputs into the hash */
static void step(Instance *I, int s, int python)
{
    const Fmu *F = I->fmu;
    double in[MAX_VR], out[MAX_VR], h = python && (s & 1) ? 2e-3 : 1e-3;
    for (size_t j = 0; j < F->n_in; j++) in[j] = 0.5 + 0.25 * I->k + 0.01 * (double)j + 1e-4 * s;
    I->bad += F->api->SetReal(I->c, F->in, F->n_in, in) != fmi2OK;
    I->bad += F->api->DoStep(I->c, I->t, h, 1) != fmi2OK;
    I->t += h;
    I->bad += F->api->GetReal(I->c, F->out, F->n_out, out) != fmi2OK;
    const unsigned char *b = (const unsigned char *)out;
    for (size_t i = 0; I->record && i < F->n_out * sizeof(double); i++) I->hash = (I->hash ^ b[i]) * 1099511628211ull;
    I->steps_done++;
}

typedef struct {
    Instance *instances;
    int n_instances, n_threads, t, steps, python, concurrent, ok;
    pthread_barrier_t *barrier;
} Work;

/* the block of instances thread t owns: [first, last) */
static int first(const Work *W) { return W->t * W->n_instances / W->n_threads; }
static int last(const Work *W) { return (W->t + 1) * W->n_instances / W->n_threads; }

static void *worker(void *arg)
{
    Work *W = arg;
    W->ok = 1;
    if (W->concurrent) {
        pthread_barrier_wait(W->barrier); /* every thread instantiates at the same instant */
        for (int k = first(W); k < last(W); k++) W->ok &= start(&W->instances[k]);
        pthread_barrier_wait(W->barrier);
        if (!W->ok) return NULL;
    }
    for (int s = 0; s < W->steps; s++)
        for (int k = first(W); k < last(W); k++) step(&W->instances[k], s, W->python);
    return NULL;
}

/* step every instance STEPS times from n_threads threads; wall time in seconds, < 0 on failure */
static double run_threads(Instance *instances, int n_instances, int n_threads, int steps, int python,
                          int concurrent)
{
    pthread_t tid[MAX_INSTANCES];
    Work work[MAX_INSTANCES];
    pthread_barrier_t barrier;
    pthread_barrier_init(&barrier, NULL, (unsigned)n_threads);
    double t0 = now();
    for (int t = 0; t < n_threads; t++) {
        work[t] = (Work){instances, n_instances, n_threads, t, steps, python, concurrent, 0, &barrier};
        if (pthread_create(&tid[t], NULL, worker, &work[t]) != 0) return -1;
    }
    int ok = 1;
    for (int t = 0; t < n_threads; t++) {
        pthread_join(tid[t], NULL);
        ok &= work[t].ok;
    }
    double elapsed = now() - t0;
    pthread_barrier_destroy(&barrier);
    return ok ? elapsed : -1;
}

/* instance k is of fmus[k % n_fmus] */
static int run(const Fmu *const *fmus, int n_fmus, int n_instances, int n_threads, int steps, int python,
               int concurrent)
{
    static Instance instances[MAX_INSTANCES];
    for (int k = 0; k < n_instances; k++) {
        instances[k] = (Instance){.fmu = fmus[k % n_fmus], .k = k, .record = 1};
        if (!concurrent && !start(&instances[k])) return 1;
    }
    if (run_threads(instances, n_instances, n_threads, steps, python, concurrent) < 0) return 1;
    int bad = 0;
    for (int k = 0; k < n_instances; k++) {
        Instance *I = &instances[k];
        printf("instance %d steps %d hash %016llx bad %d\n", k, I->steps_done, (unsigned long long)I->hash, I->bad);
        bad += I->bad;
        I->fmu->api->Terminate(I->c);
        I->fmu->api->FreeInstance(I->c);
    }
    return bad ? 1 : 0;
}

/* us per step of all instances with 1 and 2 threads, ours and theirs, best of alternating rounds */
static int bench(const Fmu *ours, const Fmu *theirs, int n_instances, int steps)
{
    static Instance sets[2][MAX_INSTANCES];
    const Fmu *fmus[2] = {ours, theirs};
    double best[2][2] = {{1e30, 1e30}, {1e30, 1e30}};
    for (int f = 0; f < 2; f++)
        for (int k = 0; k < n_instances; k++) {
            sets[f][k] = (Instance){.fmu = fmus[f], .k = k};
            if (!start(&sets[f][k])) return 1;
        }
    /* rounds of the same length for both FMUs: the faster one takes proportionally more steps
     * (short rounds would time thread start-up and scheduling, not stepping) */
    int n_steps[2] = {steps, steps};
    double warm[2];
    for (int f = 0; f < 2; f++)
        if ((warm[f] = run_threads(sets[f], n_instances, 1, steps, 0, 0)) <= 0) return 1;
    if (warm[1] < warm[0]) n_steps[1] = (int)(steps * (warm[0] / warm[1]));
    for (int round = 0; round < 12; round++)
        for (int f = 0; f < 2; f++)
            for (int threads = 1; threads <= 2; threads++) {
                double s = run_threads(sets[f], n_instances, threads, n_steps[f], 0, 0);
                if (s < 0) return 1;
                double us = 1e6 * s / n_steps[f];
                if (us < best[f][threads - 1]) best[f][threads - 1] = us;
            }
    for (int f = 0; f < 2; f++)
        for (int k = 0; k < n_instances; k++)
            if (sets[f][k].bad) return printf("bench: %d calls of instance %d were not fmi2OK\n", sets[f][k].bad, k), 1;
    printf("bench ours_1 %.4f ours_2 %.4f theirs_1 %.4f theirs_2 %.4f\n", best[0][0], best[0][1], best[1][0],
           best[1][1]);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc < 7) {
        fprintf(stderr, "usage: %s FMU_DIR MODEL_ID GUID VR_IN,... VR_OUT,... SCENARIO [ARGS...]\n", argv[0]);
        return 2;
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    static Api api, api2;
    static Fmu fmu, fmu2;
    static char uri[8192], uri2[8192];
    if (!open_fmu(argv[1], argv[2], argv[3], argv[4], argv[5], &api, &fmu, uri, sizeof uri)) return 1;
    const char *scenario = argv[6];
    const Fmu *fmus[2] = {&fmu, &fmu2};
    if (strcmp(scenario, "run") == 0 && argc >= 11) {
        int n = atoi(argv[7]), threads = atoi(argv[8]), steps = atoi(argv[9]);
        int concurrent = argc > 11 && strcmp(argv[11], "concurrent") == 0;
        if (n < 1 || n > MAX_INSTANCES || threads < 1 || threads > n) return printf("bad counts\n"), 2;
        return run(fmus, 1, n, threads, steps, strcmp(argv[10], "python") == 0, concurrent);
    }
    if (strcmp(scenario, "pair") == 0 && argc >= 13) {
        if (!open_fmu(argv[7], argv[8], argv[9], argv[10], argv[11], &api2, &fmu2, uri2, sizeof uri2)) return 1;
        int concurrent = argc > 13 && strcmp(argv[13], "concurrent") == 0;
        return run(fmus, 2, 2, 2, atoi(argv[12]), 0, concurrent);
    }
    if (strcmp(scenario, "bench") == 0 && argc >= 14) {
        int n = atoi(argv[7]), steps = atoi(argv[8]);
        if (n < 2 || n > MAX_INSTANCES) return printf("bad counts\n"), 2;
        if (!open_fmu(argv[9], argv[10], argv[11], argv[12], argv[13], &api2, &fmu2, uri2, sizeof uri2)) return 1;
        return bench(&fmu, &fmu2, n, steps);
    }
    printf("unknown scenario or missing arguments: %s\n", scenario);
    return 2;
}

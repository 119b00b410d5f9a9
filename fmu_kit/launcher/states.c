/* The launcher's FMU-state functions (see launcher.h, README.md): fmi2GetFMUstate and the
 * five others, forwarded to pythonfmu's wrapper through the proxy (proxy.c). */
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

#include "launcher.h"

/* --- FMU states ---------------------------------------------------------------------------
 * The host gets a State of the launcher's own, which holds pythonfmu's (a Python object) and
 * its serialised bytes once asked for. Every State made is on one list, so that any pointer
 * a host passes is checked before it is used: a NULL, freed or foreign state is refused with
 * a message (pythonfmu would crash on it). */

typedef struct State {
    fmi2FMUstate inner;
    char *bytes; /* serialised, or NULL */
    size_t size;
    struct State *next;
} State;

static State *states;
static pthread_mutex_t states_lock = PTHREAD_MUTEX_INITIALIZER;

static State *find_state(fmi2FMUstate state)
{
    pthread_mutex_lock(&states_lock);
    State *s = states;
    while (s && s != state) s = s->next;
    pthread_mutex_unlock(&states_lock);
    return s;
}

static State *new_state(fmi2FMUstate inner_state)
{
    State *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->inner = inner_state;
    pthread_mutex_lock(&states_lock);
    s->next = states;
    states = s;
    pthread_mutex_unlock(&states_lock);
    return s;
}

static void drop_state(State *s)
{
    pthread_mutex_lock(&states_lock);
    State **p = &states;
    while (*p && *p != s) p = &(*p)->next;
    if (*p) *p = s->next;
    pthread_mutex_unlock(&states_lock);
    free(s->bytes);
    free(s);
}

static fmi2Status not_a_state(Launcher *L, fmi2FMUstate state)
{
    say(&L->host, L->name, fmi2Error, "fmi2%s: FMUstate %p is not a live FMU state of this FMU (freed, or made by "
        "another FMU)", L->call, state);
    return fmi2Error;
}

/* Put a new pythonfmu state into *state: a new State, or the one *state already names. */
static fmi2Status hand_out(Launcher *L, fmi2FMUstate *state, fmi2FMUstate inner_state, fmi2Status s)
{
    State *old = *state ? find_state(*state) : NULL;
    if (old) {
        inner.FreeFMUstate(L->inner, &old->inner);
        old->inner = inner_state;
        free(old->bytes);
        old->bytes = NULL;
        return s;
    }
    State *made = new_state(inner_state);
    if (!made) {
        inner.FreeFMUstate(L->inner, &inner_state);
        say(&L->host, L->name, fmi2Error, "fmi2%s: out of memory", L->call);
        return fmi2Error;
    }
    *state = made;
    return s;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    Launcher *L = c;
    if (!usable(L, "GetFMUstate")) return fmi2Error;
    if (!state) return null_argument(L, "FMUstate", 0);
    if (*state && !find_state(*state)) return not_a_state(L, *state);
    fmi2FMUstate got = NULL;
    fmi2Status s = finish(L, inner.GetFMUstate(L->inner, &got));
    if (s >= fmi2Error || !got) {
        if (got && !L->dead) inner.FreeFMUstate(L->inner, &got);
        return s >= fmi2Error ? s : fmi2Error;
    }
    return hand_out(L, state, got, s);
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    Launcher *L = c;
    if (!usable(L, "SetFMUstate")) return fmi2Error;
    State *S = find_state(state);
    if (!S) return not_a_state(L, state);
    return finish(L, inner.SetFMUstate(L->inner, S->inner));
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    Launcher *L = c;
    if (!usable(L, "FreeFMUstate")) return fmi2Error;
    if (!state || !*state) return fmi2OK; /* FMI 2.0.4, 2.1.8: a NULL state is ignored */
    State *S = find_state(*state);
    if (!S) return not_a_state(L, *state);
    fmi2Status s = finish(L, inner.FreeFMUstate(L->inner, &S->inner));
    drop_state(S);
    *state = NULL;
    return s;
}

/* The state's serialised bytes, made once: by the model's own function when it shares one,
 * else through pythonfmu (asked for the size first, so that it copies no more than it has). */
static fmi2Status serialised(Launcher *L, State *S)
{
    if (S->bytes) return fmi2OK;
    char *bytes = NULL;
    size_t size = 0;
    int own = fast_dump_state(L, S->inner, &bytes, &size);
    if (own < 0) return fmi2Error;
    if (!own) {
        fmi2Status s = finish(L, inner.SerializedFMUstateSize(L->inner, S->inner, &size));
        if (s >= fmi2Error) return s;
        if (!(bytes = malloc(size ? size : 1))) return fmi2Error;
        s = finish(L, inner.SerializeFMUstate(L->inner, S->inner, bytes, size));
        if (s >= fmi2Error) {
            free(bytes);
            return s;
        }
    }
    S->bytes = bytes;
    S->size = size;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    Launcher *L = c;
    if (!usable(L, "SerializedFMUstateSize")) return fmi2Error;
    if (!size) return null_argument(L, "size", 0);
    State *S = find_state(state);
    if (!S) return not_a_state(L, state);
    fmi2Status s = serialised(L, S);
    if (s < fmi2Error) *size = S->size;
    return s;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[], size_t size)
{
    Launcher *L = c;
    if (!usable(L, "SerializeFMUstate")) return fmi2Error;
    State *S = find_state(state);
    if (!S) return not_a_state(L, state);
    fmi2Status s = serialised(L, S);
    if (s >= fmi2Error) return s;
    if (size < S->size) {
        say(&L->host, L->name, fmi2Error, "fmi2SerializeFMUstate: size = %zu is less than the state's %zu bytes "
            "(ask fmi2SerializedFMUstateSize)", size, S->size);
        return fmi2Error;
    }
    if (!serializedState && S->size) return null_argument(L, "serializedState", 0);
    memcpy(serializedState, S->bytes, S->size);
    return s;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                          fmi2FMUstate *state)
{
    Launcher *L = c;
    if (!usable(L, "DeSerializeFMUstate")) return fmi2Error;
    if (!state) return null_argument(L, "FMUstate", 0);
    if (!serializedState && size) return null_argument(L, "serializedState", 0);
    if (*state && !find_state(*state)) return not_a_state(L, *state);
    /* the model checks the bytes first: bytes that are not one of its states are refused here */
    fmi2FMUstate got = NULL;
    int own = fast_load_state(L, serializedState ? serializedState : "", size, &got);
    if (own < 0) return fmi2Error;
    fmi2Status s = fmi2OK;
    if (!own) {
        s = finish(L, inner.DeSerializeFMUstate(L->inner, serializedState, size, &got));
        if (s >= fmi2Error || !got) return s >= fmi2Error ? s : fmi2Error;
    }
    return hand_out(L, state, got, s);
}


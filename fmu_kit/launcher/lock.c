/* The process's one launcher lock (see launcher.h, README.md).
 *
 * fmi2Instantiate and fmi2Reset hold it while they start Python, load pythonfmu's wrapper
 * and let the model share its descriptor (sys._cable_launcher, which every launcher in the
 * process sets in the one interpreter). A per-library lock is not enough: each FMU (the
 * plant, the controller) carries its own copy of the launcher, with its own statics, and two
 * of them instantiated at the same instant on two threads would both start a Python, or
 * one model would take the other launcher's share function (a segfault, or the controller
 * instance stepped with the plant's descriptor).
 *
 * Every launcher carries the soname LAUNCHER_SONAME. The dynamic loader matches a bare
 * name against the sonames of the libraries already loaded, in load order, whatever path
 * and scope (RTLD_LOCAL) they were loaded with, so dlopen(LAUNCHER_SONAME, RTLD_NOLOAD)
 * gives every copy the same one, the first loaded, and its lock. The handle is never
 * closed: that copy stays mapped while anyone may use its lock. A launcher that finds none
 * (another loader namespace) uses its own.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>

#include "launcher.h"

EXPORT pthread_mutex_t cable_launcher_lock_v1 = PTHREAD_RECURSIVE_MUTEX_INITIALIZER_NP;

static pthread_mutex_t *process_lock(void)
{
    static pthread_mutex_t *found;
    pthread_mutex_t *lock = __atomic_load_n(&found, __ATOMIC_ACQUIRE);
    if (lock) return lock;
    void *first = dlopen(LAUNCHER_SONAME, RTLD_LAZY | RTLD_NOLOAD); /* never closed: it stays mapped */
    lock = first ? (pthread_mutex_t *)dlsym(first, "cable_launcher_lock_v1") : NULL;
    if (!lock) lock = &cable_launcher_lock_v1;
    __atomic_store_n(&found, lock, __ATOMIC_RELEASE); /* every thread finds the same one */
    return lock;
}

void launcher_lock(void)
{
    pthread_mutex_lock(process_lock());
}

void launcher_unlock(void)
{
    pthread_mutex_unlock(process_lock());
}

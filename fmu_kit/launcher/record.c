/* The record of the Python an FMU needs, resources/python_runtime.txt, and the FMU's folder
 * (see launcher.h, README.md): read at the first fmi2Instantiate by runtime.c. A bundled
 * runtime's paths are relative to the FMU's folder and are made absolute here. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "launcher.h"
#include "log.h"

Record record;

int is_file(const char *path)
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
int root_from_self(char *out, size_t n)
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

/* The FMU's folder, from fmuResourceLocation (<root>/resources, any FMI form of file URI) */
int root_from_uri(const char *uri, char *out, size_t n)
{
    if (!uri_to_path(uri, out, n)) return 0;
    dir_name(out); /* drop "resources" */
    return 1;
}

/* --- the bundled runtime: paths in the record are relative to the FMU's folder --------- */

char bundled_file[3 + MAX_PATHS][PATH_MAX]; /* libpython, home, stdlib, path=... made absolute */
int n_bundled_paths;

static const char *absolute(char *out, const char *root, const char *path)
{
    if (!path || !*path || !root) return path;
    if (path[0] == '/') snprintf(out, PATH_MAX, "%s", path);
    else snprintf(out, PATH_MAX, "%s/%s", root, path);
    return out;
}

/* The record's paths of a bundled runtime, made absolute; 0 if the record misses one. */
static int resolve_bundled(Record *r, const char *root, const char **paths, int n_paths)
{
    r->libpython = absolute(bundled_file[0], root, r->libpython);
    r->home = absolute(bundled_file[1], root, r->home);
    r->stdlib = absolute(bundled_file[2], root, r->stdlib);
    for (int i = 0; i < n_paths; i++) absolute(bundled_file[3 + i], root, paths[i]);
    n_bundled_paths = n_paths;
    /* the joined path, for messages */
    size_t need = 1;
    for (int i = 0; i < n_paths; i++) need += strlen(bundled_file[3 + i]) + 1;
    char *joined = calloc(1, need);
    if (!joined) return 0;
    for (int i = 0; i < n_paths; i++) {
        if (i) strcat(joined, ":");
        strcat(joined, bundled_file[3 + i]);
    }
    free(r->pythonpath);
    r->pythonpath = joined;
    return 1;
}

int read_record(const char *root)
{
    const char *paths[MAX_PATHS];
    int n_paths = 0;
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
    if (!mem || fclose(mem) != 0 || !text) {
        free(text);
        return 0;
    }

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
        else if (strcmp(key, "runtime") == 0) r.bundled = strcmp(value, "bundled") == 0;
        else if (strcmp(key, "requires") == 0) r.requires = value;
        else if (strcmp(key, "path") == 0 && *value) {
            if (r.pythonpath[0]) strcat(r.pythonpath, ":");
            strcat(r.pythonpath, value);
            if (n_paths < MAX_PATHS) paths[n_paths++] = value;
        }
    }
    if (r.bundled && !resolve_bundled(&r, root, paths, n_paths)) {
        free(r.text);
        free(r.pythonpath);
        return 0;
    }
    free(record.text);
    free(record.pythonpath);
    record = r;
    return 1;
}

/*
 * FMI 2.0 co-simulation status shim around pythonfmu's export library.
 *
 * pythonfmu turns every Python exception into fmi2Fatal (and drops the Python instance, so a
 * later call would dereference a null object), and a do_step that returns False into
 * fmi2Discard. Our FMUs need fmi2Error for invalid parameters and inputs, and must never let a
 * host crash. This library is the FMU's binary; it loads pythonfmu's library from the same
 * folder (libpythonfmu-export.so on Linux, pythonfmu-export.dll on Windows) and forwards every
 * call, then:
 *   - after fmi2ExitInitializationMode and fmi2DoStep it reads the slave's Integer variable
 *     with value reference 0 ("status": 0 ok, 2 discard, 3 error) and returns fmi2Error when
 *     the slave reported an error (the slave has logged the reason);
 *   - once an instance has returned fmi2Error only getters, fmi2Reset, fmi2GetFMUstate,
 *     fmi2SetFMUstate, fmi2Terminate and fmi2FreeInstance are forwarded; after fmi2Fatal only
 *     fmi2FreeInstance is; other calls return fmi2Error with a logged message;
 *   - it keeps the FMI 2.0 co-simulation state machine (instantiated -> initialization mode ->
 *     stepping -> terminated; fmi2Reset back to instantiated) and refuses calls out of order;
 *   - it checks value references, their types and who may set them (outputs never, fixed
 *     parameters only before fmi2ExitInitializationMode) against resources/fmi_variables.txt,
 *     written by the build, so a wrong reference is fmi2Error instead of pythonfmu's fatal;
 *   - it hands out and accepts only FMU states it knows (a freed or foreign state pointer is
 *     refused instead of crashing the host), and reads the slave's verdict after
 *     fmi2SetFMUstate (the slave refuses a malformed state);
 *   - it keeps a registry of its live instances: a call with a pointer that is not one (an
 *     instance freed before, fmi2FreeInstance twice, a foreign pointer) is refused and reported
 *     on stderr (the host's logger belongs to the instance, which is gone);
 *   - before pythonfmu instantiates, it checks that the slave script named by
 *     resources/slavemodule.txt exists and, when an interpreter is running, compiles. pythonfmu
 *     0.7.0 calls Py_Finalize on the host's interpreter and then crashes when a script that
 *     no longer compiles is instantiated in a process that imported that module before, and
 *     dereferences a null class when the script is missing; here that instantiation returns
 *     NULL with the reason logged;
 *   - it passes pythonfmu a resource location pythonfmu decodes correctly (pythonfmu decodes
 *     only %20 and only the "file://" form);
 *   - it parks freed instances (reset) and serves the next fmi2Instantiate of the same FMU from
 *     them, since pythonfmu's fmi2Instantiate leaks Python objects at every call (see "parked
 *     instances" below); and it answers fmi2LastSuccessfulTime and fmi2Terminated itself, since
 *     pythonfmu's fmi2Reset clears neither;
 *   - process exit (Linux): pythonfmu keeps its interpreter state in a static std::shared_ptr
 *     whose destructor runs from exit() before the library's own unload hook
 *     (finalizePythonInterpreter), which then reads the freed state. This shim (linked
 *     nodelete, so it stays loaded) registers an exit handler after loading the export library,
 *     so it runs first and releases the state through that same hook: the static destructor
 *     and the unload hook then find nothing to free. Calls arriving after that handler (a host
 *     freeing instances from its own exit handlers) are refused, since the interpreter may be
 *     gone. On Windows the DLL's DllMain runs that hook before the C runtime's destructors, in
 *     the safe order, so nothing is done there.
 * Written for this project; the FMI 2.0 types are declared here to keep it self-contained.
 */
#ifdef _WIN32
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf formats (%zu) with the mingw runtime */
#define WIN32_LEAN_AND_MEAN
#include <windows.h>
#else
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#endif
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define STATUS_VR 0
#define SLAVE_ERROR 3
#define PATH_MAX_LEN 4096

/* --- platform layer: the library beside this one, its symbols, one lock ------------------- */
#ifdef _WIN32
#define EXPORT __declspec(dllexport)
#define INNER_NAME "pythonfmu-export.dll"
typedef HMODULE Lib;
static SRWLOCK g_lock = SRWLOCK_INIT;
static void lock(void) { AcquireSRWLockExclusive(&g_lock); }
static void unlock(void) { ReleaseSRWLockExclusive(&g_lock); }
static void *lib_symbol(Lib lib, const char *name) { return (void *)(INT_PTR)GetProcAddress(lib, name); }

/* this DLL's own path (UTF-8); the DLL is pinned, as the Linux shim is nodelete */
static int self_path(char *out, size_t cap) {
    HMODULE self = NULL;
    wchar_t wide[PATH_MAX_LEN];
    if (!GetModuleHandleExW(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_PIN,
                            (LPCWSTR)(void *)&self_path, &self))
        return 0;
    DWORD n = GetModuleFileNameW(self, wide, PATH_MAX_LEN);
    if (n == 0 || n >= PATH_MAX_LEN) return 0;
    return WideCharToMultiByte(CP_UTF8, 0, wide, -1, out, (int)cap, NULL, NULL) > 0;
}

static Lib open_inner(const char *path, char *err, size_t cap) {
    wchar_t wide[PATH_MAX_LEN];
    if (!MultiByteToWideChar(CP_UTF8, 0, path, -1, wide, PATH_MAX_LEN)) {
        snprintf(err, cap, "path too long");
        return NULL;
    }
    /* its dependencies (python3.dll, the C++ runtime) are searched from its folder first */
    Lib lib = LoadLibraryExW(wide, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
    if (!lib) snprintf(err, cap, "LoadLibrary error %lu", (unsigned long)GetLastError());
    return lib;
}

/* the Python C API of the interpreter pythonfmu uses: its DLL imports python3.dll */
static void *python_symbol(const char *name) {
    HMODULE py = GetModuleHandleA("python3.dll");
    return py ? (void *)(INT_PTR)GetProcAddress(py, name) : NULL;
}

static FILE *open_file(const char *path) {
    wchar_t wide[PATH_MAX_LEN];
    if (!MultiByteToWideChar(CP_UTF8, 0, path, -1, wide, PATH_MAX_LEN)) return NULL;
    return _wfopen(wide, L"rb");
}
#else
#define EXPORT __attribute__((visibility("default")))
#define INNER_NAME "libpythonfmu-export.so"
typedef void *Lib;
static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static void lock(void) { pthread_mutex_lock(&g_lock); }
static void unlock(void) { pthread_mutex_unlock(&g_lock); }
static void *lib_symbol(Lib lib, const char *name) { return dlsym(lib, name); }

static int self_path(char *out, size_t cap) {
    Dl_info info;
    if (!dladdr((void *)&self_path, &info) || !info.dli_fname || strlen(info.dli_fname) >= cap) return 0;
    strcpy(out, info.dli_fname);
    return 1;
}

static Lib open_inner(const char *path, char *err, size_t cap) {
    /* never closed: glibc pins it anyway (it defines unique C++ symbols), and the exit handler
       below calls into it */
    Lib lib = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_DEEPBIND | RTLD_NODELETE);
    if (!lib) snprintf(err, cap, "%s", dlerror());
    return lib;
}

/* the export library takes the Python C API from the process (the host's interpreter, or a
   libpython the host preloaded) */
static void *python_symbol(const char *name) { return dlsym(RTLD_DEFAULT, name); }

static FILE *open_file(const char *path) { return fopen(path, "rb"); }
#endif

/* --- the export library, loaded once per process ------------------------------------------ */
#define INNER_FUNCTIONS(X)                                                                         \
    X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetDebugLogging) X(fmi2SetupExperiment)           \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset)     \
    X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) X(fmi2SetReal)             \
    X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate) X(fmi2SetFMUstate)     \
    X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize) X(fmi2SerializeFMUstate)                     \
    X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative) X(fmi2SetRealInputDerivatives)      \
    X(fmi2GetRealOutputDerivatives) X(fmi2DoStep) X(fmi2CancelStep) X(fmi2GetStatus)               \
    X(fmi2GetRealStatus) X(fmi2GetIntegerStatus) X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)
#define INDEX(fn) I_##fn,
enum { INNER_FUNCTIONS(INDEX) N_INNER };
#define NAME(fn) #fn,
static const char *INNER_NAMES[] = {INNER_FUNCTIONS(NAME)};

static Lib g_inner;            /* NULL until loaded */
static void *g_fn[N_INNER];    /* its functions, by I_* */
static void (*g_finalize)(void); /* its finalizePythonInterpreter, if it has one */
static volatile int g_exiting; /* the exit handler has run */
static char g_self_name[256] = "fmu";

/* the function of the export library with index I_fn, as a pointer of type TYPE */
#define INNER(fn, TYPE) ((TYPE)g_fn[I_##fn])

#ifndef _WIN32
static void release_python_state_at_exit(void) {
    lock();
    g_exiting = 1;
    unlock();
    if (g_finalize) g_finalize();
}
#endif

/* load the export library beside this one (once); 0 with a message in err on failure */
static int load_inner(char *err, size_t cap) {
    char path[PATH_MAX_LEN];
    int ok = 0;
    lock();
    if (g_inner) {
        unlock();
        return 1;
    }
    if (!self_path(path, sizeof path)) {
        snprintf(err, cap, "cannot find the path of this FMU's binary");
        goto done;
    }
    char *slash = strrchr(path, '/');
#ifdef _WIN32
    char *backslash = strrchr(path, '\\');
    if (backslash && (!slash || backslash > slash)) slash = backslash;
#endif
    const char *base = slash ? slash + 1 : path;
    snprintf(g_self_name, sizeof g_self_name, "%s", base);
    size_t dir = slash ? (size_t)(slash - path) + 1 : 0;
    if (dir + strlen(INNER_NAME) + 1 > sizeof path) {
        snprintf(err, cap, "path too long");
        goto done;
    }
    strcpy(path + dir, INNER_NAME);
    Lib lib = open_inner(path, err, cap);
    if (!lib) goto done;
    for (int i = 0; i < N_INNER; i++) {
        g_fn[i] = lib_symbol(lib, INNER_NAMES[i]);
        if (!g_fn[i]) {
            snprintf(err, cap, "%s has no function %s", path, INNER_NAMES[i]);
            goto done; /* left loaded, as a loaded library always is here */
        }
    }
    g_finalize = (void (*)(void))lib_symbol(lib, "finalizePythonInterpreter");
    g_inner = lib;
#ifndef _WIN32
    /* this library stays loaded (its exit handler must outlive a host's dlclose), and the
       handler, registered after the export library's static destructors, runs before them */
    self_path(path, sizeof path);
    dlopen(path, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
    if (g_finalize) atexit(release_python_state_at_exit);
#endif
    ok = 1;
done:
    unlock();
    return ok;
}

/* --- instances ------------------------------------------------------------------------------ */
enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEPPING, MODE_TERMINATED };
static const char *MODE_NAMES[] = {"instantiated", "initialization mode", "stepping", "terminated"};

typedef struct {
    fmi2FMUstate ptr;
    int mode; /* the mode the instance was in when the state was taken */
} KnownState;

typedef struct {
    fmi2Component inner;
    const fmi2CallbackFunctions *cb;
    char *name;
    int errored; /* returned fmi2Error: the Python instance is intact */
    int fatal;   /* returned fmi2Fatal: pythonfmu dropped the Python instance */
    int mode;    /* MODE_*: where the instance is in the FMI state machine */
    char *types; /* per value reference: R, I, B, S (NULL: no table, nothing is checked) */
    char *kinds; /* per value reference: f fixed parameter, t tunable, i input, o output, l local */
    size_t n_vars;
    KnownState *states;
    size_t n_states, cap_states;
    fmi2CallbackFunctions *inner_cb; /* what pythonfmu logs through (it keeps the pointer): shim_logger, then
                                        the host's logger; its componentEnvironment is this Shim */
    char *key;                       /* what a parked instance must match to serve this one (see park) */
    double last_time;                /* fmi2LastSuccessfulTime (NaN before any step), and */
    int terminated;                  /* fmi2Terminated, as pythonfmu defines them; kept here since
                                        pythonfmu's fmi2Reset clears neither */
    int log_on;                     /* the host's debug logging (fmi2Instantiate, fmi2SetDebugLogging) */
    char **log_categories;          /* ... and its categories (none: all) */
    size_t n_log_categories;
} Shim;

static void shim_log(Shim *s, fmi2Status st, const char *msg) {
    if (s && s->cb && s->cb->logger)
        s->cb->logger(s->cb->componentEnvironment, s->name ? s->name : "", st, "logStatusError", "%s", msg);
}

/* pythonfmu 0.7 forwards its slave's messages only while debug logging is on, so a host with
 * logging off (fmpy's default) would see fmi2Error without the reason. pythonfmu logs through this
 * function instead, always: warnings, discards, errors and fatal messages always reach the host's
 * logger; the others only while the host has debug logging on for their category. The message is
 * passed on as data ("%s"), never as a format. */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status st, fmi2String category,
                        fmi2String message, ...) {
    Shim *s = env;
    if (!s || !s->cb || !s->cb->logger) return;
    int show = st >= fmi2Warning;
    if (!show && s->log_on) {
        show = s->n_log_categories == 0;
        for (size_t i = 0; !show && i < s->n_log_categories; i++)
            show = category && strcmp(category, s->log_categories[i]) == 0;
    }
    if (show)
        s->cb->logger(s->cb->componentEnvironment, s->name ? s->name : (instance ? instance : ""), st,
                      category ? category : "", "%s", message ? message : "");
}

static void free_log_categories(Shim *s) {
    for (size_t i = 0; i < s->n_log_categories; i++) free(s->log_categories[i]);
    free(s->log_categories);
    s->log_categories = NULL;
    s->n_log_categories = 0;
}

/* a message for no instance's logger (there is no live instance to log through) */
static void report(const char *fn, const char *what) {
    fprintf(stderr, "%s: %s refused: %s\n", g_self_name, fn, what);
    fflush(stderr);
}

/* the registry of live instances: every call checks its pointer against it */
static Shim **g_live;
static size_t g_n_live, g_cap_live;

static int register_live(Shim *s) {
    int ok = 1;
    lock();
    if (g_n_live == g_cap_live) {
        size_t ncap = g_cap_live ? 2 * g_cap_live : 8;
        Shim **a = realloc(g_live, ncap * sizeof *a);
        if (a) {
            g_live = a;
            g_cap_live = ncap;
        } else {
            ok = 0;
        }
    }
    if (ok) g_live[g_n_live++] = s;
    unlock();
    return ok;
}

/* remove c from the registry; 1 if it was there */
static int unregister_live(fmi2Component c) {
    int found = 0;
    lock();
    for (size_t i = 0; i < g_n_live; i++) {
        if (g_live[i] == c) {
            g_live[i] = g_live[--g_n_live];
            found = 1;
            break;
        }
    }
    unlock();
    return found;
}

/* c as a live instance, or NULL (reported) when it is none or the process is exiting */
static Shim *live(fmi2Component c, const char *fn) {
    int found = 0, exiting;
    lock();
    exiting = g_exiting;
    for (size_t i = 0; i < g_n_live && !found; i++) found = g_live[i] == c;
    unlock();
    if (found && !exiting) return c;
    char what[200];
    if (exiting)
        snprintf(what, sizeof what, "the process is exiting (the FMU's Python state is released)");
    else if (!c)
        snprintf(what, sizeof what, "null instance");
    else
        snprintf(what, sizeof what, "%p is not a live instance of this FMU (freed before, or not returned by its "
                 "fmi2Instantiate)", c);
    report(fn, what);
    return NULL;
}

/* --- resources ------------------------------------------------------------------------------ */
/* the folder of a resource location: a file URI ("file:///dir", "file:/dir",
   "file://localhost/dir", percent-encoded) or a plain path; 0 if it does not fit */
static int resource_dir(const char *uri, char *out, size_t cap) {
    size_t k = 0;
    if (strncmp(uri, "file://", 7) == 0) {
        uri += 7;
        if (strncmp(uri, "localhost/", 10) == 0) uri += 9;
    } else if (strncmp(uri, "file:", 5) == 0) {
        uri += 5;
    }
    for (const char *c = uri; *c; c++) { /* percent-decode */
        unsigned int byte;
        if (k + 1 >= cap) return 0;
        if (c[0] == '%' && c[1] && c[2] && sscanf(c + 1, "%2x", &byte) == 1) {
            out[k++] = (char)byte;
            c += 2;
        } else {
            out[k++] = *c;
        }
    }
    out[k] = 0;
    while (k > 1 && out[k - 1] == '/') out[--k] = 0;
#ifdef _WIN32
    if (out[0] == '/' && out[1] && out[2] == ':') memmove(out, out + 1, k); /* "/C:/dir" */
#endif
    return k > 0;
}

/* the location of dir as pythonfmu decodes it (it strips "file://", "file:///" on Windows,
   and turns only %20 into a space); 0 if it cannot be written so */
static int pythonfmu_location(const char *dir, char *out, size_t cap) {
#ifdef _WIN32
    const char *prefix = "file:///";
#else
    const char *prefix = "file://";
#endif
    size_t k = strlen(prefix);
    if (strstr(dir, "%20") || k >= cap) return 0;
    strcpy(out, prefix);
    for (const char *c = dir; *c; c++) {
        if (k + 4 >= cap) return 0;
        if (*c == ' ') {
            memcpy(out + k, "%20", 3);
            k += 3;
        } else {
            out[k++] = *c;
        }
    }
    out[k] = 0;
    return 1;
}

/* the whole file at dir/name (NUL-terminated, malloc'd), or NULL */
static char *read_resource(const char *dir, const char *name, size_t max_bytes) {
    char path[PATH_MAX_LEN];
    if ((size_t)snprintf(path, sizeof path, "%s/%s", dir, name) >= sizeof path) return NULL;
    FILE *f = open_file(path);
    if (!f) return NULL;
    size_t n = 0, cap = 4096;
    char *buf = malloc(cap + 1);
    while (buf) {
        size_t got = fread(buf + n, 1, cap - n, f);
        n += got;
        if (n < cap) break;
        if (cap >= max_bytes) { /* too large to be ours */
            free(buf);
            buf = NULL;
            break;
        }
        cap *= 2;
        char *b = realloc(buf, cap + 1);
        if (!b) free(buf);
        buf = b;
    }
    int failed = ferror(f);
    fclose(f);
    if (!buf) return NULL;
    if (failed) {
        free(buf);
        return NULL;
    }
    buf[n] = 0;
    return buf;
}

/* resources/fmi_variables.txt: one line "vr type kind name" per variable (see build.py) */
static void load_variables(Shim *s, const char *dir) {
    char *text = read_resource(dir, "fmi_variables.txt", 16 << 20);
    if (!text) return;
    size_t cap = 0;
    unsigned long vr;
    char type, kind;
    for (char *line = text; line && *line;) {
        char *next = strchr(line, '\n');
        if (next) *next++ = 0;
        if (sscanf(line, "%lu %c %c", &vr, &type, &kind) == 3 && vr <= 100000) {
            if (vr >= cap) {
                size_t ncap = vr + 64;
                char *t = realloc(s->types, ncap), *q = realloc(s->kinds, ncap);
                if (t) s->types = t;
                if (q) s->kinds = q;
                if (!t || !q) break;
                memset(s->types + cap, 0, ncap - cap);
                memset(s->kinds + cap, 0, ncap - cap);
                cap = ncap;
            }
            s->types[vr] = type;
            s->kinds[vr] = kind;
            if (vr + 1 > s->n_vars) s->n_vars = vr + 1;
        }
        line = next;
    }
    free(text);
}

/* --- the slave script ------------------------------------------------------------------------ */
typedef struct PyObj PyObj;
#define PY_FILE_INPUT 257 /* Py_file_input */

/* the parts of the Python C API the check uses (stable ABI functions, no macros) */
typedef struct {
    int (*IsInitialized)(void);
    int (*GILState_Ensure)(void);
    void (*GILState_Release)(int);
    PyObj *(*CompileString)(const char *, const char *, int);
    PyObj *(*EvalCode)(PyObj *, PyObj *, PyObj *);
    PyObj *(*GetBuiltins)(void);
    PyObj *(*SysGetObject)(const char *);
    PyObj *(*DictNew)(void);
    PyObj *(*DictCopy)(PyObj *);
    PyObj *(*DictGetItemString)(PyObj *, const char *);
    int (*DictSetItemString)(PyObj *, const char *, PyObj *);
    PyObj *(*ModuleGetDict)(PyObj *);
    PyObj *(*DecodeFSDefault)(const char *);
    PyObj *(*FromString)(const char *);
    int (*ListInsert)(PyObj *, long long, PyObj *);
    long long (*ListSize)(PyObj *);
    PyObj *(*ListGetItem)(PyObj *, long long);
    int (*SequenceDelItem)(PyObj *, long long);
    PyObj *(*ImportModule)(const char *);
    PyObj *(*GetAttrString)(PyObj *, const char *);
    PyObj *(*CallFunctionObjArgs)(PyObj *, ...);
    PyObj *(*UnicodeJoin)(PyObj *, PyObj *);
    PyObj *(*Str)(PyObj *);
    PyObj *(*AsUTF8String)(PyObj *);
    char *(*BytesAsString)(PyObj *);
    void (*ErrFetch)(PyObj **, PyObj **, PyObj **);
    void (*ErrNormalize)(PyObj **, PyObj **, PyObj **);
    void (*ErrClear)(void);
    void (*DecRef)(PyObj *);
    PyObj *(*BuildValue)(const char *, ...);
} PyApi;

static int python_api(PyApi *py) {
    void **slots = (void **)py;
    static const char *names[] = {
        "Py_IsInitialized", "PyGILState_Ensure", "PyGILState_Release", "Py_CompileString", "PyEval_EvalCode",
        "PyEval_GetBuiltins", "PySys_GetObject", "PyDict_New", "PyDict_Copy", "PyDict_GetItemString",
        "PyDict_SetItemString", "PyModule_GetDict", "PyUnicode_DecodeFSDefault", "PyUnicode_FromString",
        "PyList_Insert", "PyList_Size", "PyList_GetItem", "PySequence_DelItem", "PyImport_ImportModule",
        "PyObject_GetAttrString", "PyObject_CallFunctionObjArgs", "PyUnicode_Join", "PyObject_Str",
        "PyUnicode_AsUTF8String", "PyBytes_AsString", "PyErr_Fetch", "PyErr_NormalizeException", "PyErr_Clear",
        "Py_DecRef", "Py_BuildValue"};
    if (sizeof names / sizeof names[0] != sizeof(PyApi) / sizeof(void *)) return 0;
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
        slots[i] = python_symbol(names[i]); /* data and function pointers have one size here */
        if (!slots[i]) return 0;
    }
    return 1;
}

static void py_release(PyApi *py, PyObj *o) {
    if (o) py->DecRef(o);
}

/* the pending Python exception as text (its traceback's end when it is long), then cleared */
static void python_error(PyApi *py, char *msg, size_t cap) {
    PyObj *type = NULL, *value = NULL, *tb = NULL;
    py->ErrFetch(&type, &value, &tb);
    py->ErrNormalize(&type, &value, &tb);
    PyObj *text = NULL;
    PyObj *traceback = py->ImportModule("traceback");
    PyObj *format = traceback ? py->GetAttrString(traceback, "format_exception") : NULL;
    PyObj *none = py->BuildValue(""); /* a new reference to None */
    PyObj *lines = format && type && none
                       ? py->CallFunctionObjArgs(format, type, value ? value : none, tb ? tb : none, NULL)
                       : NULL;
    PyObj *empty = lines ? py->FromString("") : NULL;
    if (empty) text = py->UnicodeJoin(empty, lines);
    if (!text && value) {
        py->ErrClear();
        text = py->Str(value);
    }
    PyObj *encoded = text ? py->AsUTF8String(text) : NULL;
    const char *s = encoded ? py->BytesAsString(encoded) : NULL;
    if (!s) s = "unknown error";
    size_t n = strlen(s);
    while (n > 0 && s[n - 1] == '\n') n--;
    size_t skip = n + 1 > cap ? n + 1 - cap : 0; /* keep the end: the exception itself */
    snprintf(msg, cap, "%.*s", (int)(n - skip), s + skip);
    PyObj *objs[] = {encoded, text, empty, lines, none, format, traceback, type, value, tb};
    for (size_t i = 0; i < sizeof objs / sizeof objs[0]; i++) py_release(py, objs[i]);
    py->ErrClear();
}

/* scripts that imported before, as (FNV-1a hash of module name and source, the module object
   then cached): instantiating the same files again skips the check (compiling costs ~10 ms) */
#define N_VERIFIED 64
static struct {
    unsigned long long hash;
    const void *cached;
} g_verified[N_VERIFIED];
static size_t g_n_verified;

static unsigned long long fnv1a(const char *a, const char *b) {
    unsigned long long h = 1469598103934665603ULL;
    for (const char *p = a; *p; p++) h = (h ^ (unsigned char)*p) * 1099511628211ULL;
    h = (h ^ 0xffu) * 1099511628211ULL;
    for (const char *p = b; *p; p++) h = (h ^ (unsigned char)*p) * 1099511628211ULL;
    return h;
}

static int verified(unsigned long long hash, const void *cached, int add) {
    int found = 0;
    lock();
    for (size_t i = 0; i < g_n_verified && i < N_VERIFIED && !found; i++)
        found = g_verified[i].hash == hash && g_verified[i].cached == cached;
    if (add && !found) {
        g_verified[g_n_verified % N_VERIFIED].hash = hash;
        g_verified[g_n_verified % N_VERIFIED].cached = cached;
        g_n_verified++;
    }
    unlock();
    return found;
}

/* whether the slave script imports in the running interpreter as pythonfmu will run it: it
   compiles, and its module code runs (in the cached module's namespace copy when the module
   was imported before, as pythonfmu then runs it; else in a fresh one, as an import), with
   the resources folder first on sys.path. 1 also when no interpreter runs: nothing can then
   have imported the module, and pythonfmu's own import reports the error safely. Otherwise 0
   with Python's message in msg. The module code runs side-effect free by the slaves' rules. */
static int python_imports(const char *source, const char *path, const char *dir, const char *module, char *msg,
                          size_t cap, unsigned long long *script_hash) {
    PyApi py;
    *script_hash = fnv1a(module, source);
    if (!python_api(&py) || !py.IsInitialized()) return 1;
    int gil = py.GILState_Ensure();
    int ok = 0;
    PyObj *globals = NULL, *locals = NULL, *entry = NULL, *result = NULL;
    PyObj *sys_path = py.SysGetObject("path"); /* borrowed */
    PyObj *modules = py.SysGetObject("modules");
    PyObj *cached = modules ? py.DictGetItemString(modules, module) : NULL;
    unsigned long long hash = *script_hash;
    if (verified(hash, cached, 0)) {
        py.GILState_Release(gil);
        return 1;
    }
    PyObj *code = py.CompileString(source, path, PY_FILE_INPUT);
    if (!code) goto fail;
    if (cached) {
        PyObj *namespace = py.ModuleGetDict(cached);
        globals = namespace ? py.DictCopy(namespace) : NULL;
        locals = py.DictNew();
    } else {
        globals = py.DictNew();
        PyObj *name = py.FromString(module), *file = py.DecodeFSDefault(path);
        if (!globals || !name || !file || py.DictSetItemString(globals, "__name__", name) ||
            py.DictSetItemString(globals, "__file__", file) ||
            py.DictSetItemString(globals, "__builtins__", py.GetBuiltins())) {
            py_release(&py, name);
            py_release(&py, file);
            goto fail;
        }
        py_release(&py, name);
        py_release(&py, file);
    }
    if (!globals || (cached && !locals)) goto fail;
    entry = py.DecodeFSDefault(dir);
    if (!entry || !sys_path || py.ListInsert(sys_path, 0, entry)) goto fail;
    result = py.EvalCode(code, globals, locals ? locals : globals);
    if (!result) python_error(&py, msg, cap); /* before sys.path is touched again */
    for (long long i = 0, n = py.ListSize(sys_path); i < n; i++) { /* our entry, wherever it is now */
        if (py.ListGetItem(sys_path, i) == entry) {
            py.SequenceDelItem(sys_path, i);
            break;
        }
    }
    py.ErrClear();
    ok = result != NULL;
    if (ok) verified(hash, cached, 1);
    goto done;
fail:
    python_error(&py, msg, cap);
done:
    py_release(&py, result);
    py_release(&py, entry);
    py_release(&py, locals);
    py_release(&py, globals);
    py_release(&py, code);
    py.GILState_Release(gil);
    return ok;
}

/* the slave script pythonfmu will load exists and imports; 0 with the reason in msg. Its hash
   (module name and source) in *script_hash. */
static int check_slave_script(const char *dir, char *msg, size_t cap, unsigned long long *script_hash) {
    char *module = read_resource(dir, "slavemodule.txt", 4096);
    if (!module) {
        snprintf(msg, cap, "cannot read %s/slavemodule.txt (the name of the slave script)", dir);
        return 0;
    }
    char *end = strchr(module, '\n'); /* pythonfmu reads the first line */
    if (end) *end = 0;
    if (!*module) {
        snprintf(msg, cap, "%s/slavemodule.txt names no slave script", dir);
        free(module);
        return 0;
    }
    char name[512], path[PATH_MAX_LEN + 512];
    snprintf(name, sizeof name, "%s.py", module);
    snprintf(path, sizeof path, "%s/%s", dir, name);
    char *source = read_resource(dir, name, 64 << 20);
    if (!source) {
        snprintf(msg, cap, "cannot read the slave script %s", path);
        free(module);
        return 0;
    }
    char why[1200];
    int ok = python_imports(source, path, dir, module, why, sizeof why, script_hash);
    free(source);
    free(module);
    if (!ok) snprintf(msg, cap, "the slave script %s does not import:\n%s", path, why);
    return ok;
}

static int check_refs(Shim *s, const char *fn, const fmi2ValueReference vr[], size_t n, const void *values,
                      char type, int setting) {
    char msg[320];
    if (n > 0 && (!vr || !values)) {
        snprintf(msg, sizeof msg, "%s: null value reference or value array for %zu values", fn, n);
        shim_log(s, fmi2Error, msg);
        return 0;
    }
    if (!s->types) return 1;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= s->n_vars || !s->types[vr[i]]) {
            snprintf(msg, sizeof msg, "%s: value reference %u does not exist", fn, vr[i]);
            shim_log(s, fmi2Error, msg);
            return 0;
        }
        if (s->types[vr[i]] != type) {
            snprintf(msg, sizeof msg, "%s: value reference %u is of type %c, not %c", fn, vr[i], s->types[vr[i]], type);
            shim_log(s, fmi2Error, msg);
            return 0;
        }
        if (setting) {
            char kind = s->kinds[vr[i]];
            int before_init = s->mode == MODE_INSTANTIATED || s->mode == MODE_INIT;
            const char *why = NULL;
            if (kind == 'o') why = "it is an output";
            else if ((kind == 'f' || kind == 'l') && !before_init) why = "it can only be set before fmi2ExitInitializationMode";
            if (why) {
                snprintf(msg, sizeof msg, "%s: value reference %u cannot be set in %s: %s", fn, vr[i], MODE_NAMES[s->mode], why);
                shim_log(s, fmi2Error, msg);
                return 0;
            }
        }
    }
    if (setting && type == 'S') {
        const fmi2String *v = values;
        for (size_t i = 0; i < n; i++) {
            if (!v[i]) {
                snprintf(msg, sizeof msg, "%s: null string for value reference %u", fn, vr[i]);
                shim_log(s, fmi2Error, msg);
                return 0;
            }
        }
    }
    return 1;
}

/* the call is allowed in the current mode (a bit set of 1 << MODE_*) */
static int mode_ok(Shim *s, const char *fn, int allowed) {
    if (allowed & (1 << s->mode)) return 1;
    char msg[256];
    snprintf(msg, sizeof msg, "%s refused: not allowed in %s (FMI 2.0 co-simulation state machine)", fn,
             MODE_NAMES[s->mode]);
    shim_log(s, fmi2Error, msg);
    return 0;
}

#define ANY ((1 << MODE_INSTANTIATED) | (1 << MODE_INIT) | (1 << MODE_STEPPING) | (1 << MODE_TERMINATED))
#define LIVE ((1 << MODE_INSTANTIATED) | (1 << MODE_INIT) | (1 << MODE_STEPPING))

static KnownState *find_state(Shim *s, fmi2FMUstate st) {
    for (size_t i = 0; i < s->n_states; i++)
        if (s->states[i].ptr == st) return &s->states[i];
    return NULL;
}

static int remember_state(Shim *s, fmi2FMUstate st, int mode) {
    KnownState *known = find_state(s, st);
    if (known) {
        known->mode = mode;
        return 1;
    }
    if (s->n_states == s->cap_states) {
        size_t ncap = s->cap_states ? 2 * s->cap_states : 8;
        KnownState *a = realloc(s->states, ncap * sizeof *a);
        if (!a) return 0;
        s->states = a;
        s->cap_states = ncap;
    }
    s->states[s->n_states].ptr = st;
    s->states[s->n_states].mode = mode;
    s->n_states++;
    return 1;
}

static int known_state(Shim *s, const char *fn, fmi2FMUstate st) {
    if (st && find_state(s, st)) return 1;
    char msg[256];
    snprintf(msg, sizeof msg, "%s: FMU state %p was not created by this instance or has been freed", fn, st);
    shim_log(s, fmi2Error, msg);
    return 0;
}

/* the outcome of a forwarded call: remember errors and fatals */
static fmi2Status track(Shim *s, fmi2Status st) {
    if (st == fmi2Error) s->errored = 1;
    if (st == fmi2Fatal) s->fatal = 1;
    return st;
}

static fmi2Status refuse(Shim *s, const char *fn) {
    char msg[256];
    snprintf(msg, sizeof msg, "%s refused: this instance returned %s before; only %s", fn,
             s->fatal ? "fmi2Fatal" : "fmi2Error",
             s->fatal ? "fmi2FreeInstance is allowed" : "getters, fmi2Reset, fmi2SetFMUstate, fmi2Terminate and fmi2FreeInstance are allowed");
    shim_log(s, fmi2Error, msg);
    return fmi2Error;
}

/* the slave's own verdict (Integer VR 0) after a call that can fail */
static fmi2Status slave_verdict(Shim *s, fmi2Status st) {
    if (st > fmi2Discard) return track(s, st);
    fmi2ValueReference vr = STATUS_VR;
    fmi2Integer code = 0;
    fmi2Status (*get)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]) =
        INNER(fmi2GetInteger, fmi2Status(*)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]));
    if (get(s->inner, &vr, 1, &code) == fmi2OK && code == SLAVE_ERROR) return track(s, fmi2Error);
    return st;
}

/* s: the live instance c, or return fmi2Error; then refuse what an errored instance may not do */
#define GUARD(fn, allow_after_error)                                     \
    Shim *s = live(c, fn);                                               \
    if (!s) return fmi2Error;                                            \
    if (s->fatal || (s->errored && !(allow_after_error))) return refuse(s, fn);


EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

typedef fmi2Component (*InstantiateFn)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                       fmi2Boolean, fmi2Boolean);
typedef void (*FreeFn)(fmi2Component);

/* --- parked instances -------------------------------------------------------------------------
 * pythonfmu 0.7.0 leaks about a kilobyte of Python objects each time it constructs an instance
 * (findClass re-runs the slave script and keeps, for every class it defines, a list of its MRO
 * and each entry's repr and UTF-8 bytes; the resource path it puts on sys.path), so a process
 * that instantiates and frees an FMU many times (a sweep worker, a host that re-creates
 * instances per run) grows without bound. fmi2FreeInstance therefore resets the instance
 * (pythonfmu's fmi2Reset builds a new Python slave object from the class: the state of a fresh
 * instance) and parks it; fmi2Instantiate takes a parked instance whose key matches (the same
 * slave script by hash, GUID, resource location and visibility) instead of constructing one.
 * The host's callbacks and instance name are the new ones: pythonfmu logs through a callback
 * structure the shim owns and rewrites, and shim_logger names the current instance. At most
 * N_PARKED are kept; the oldest beyond that is freed for real. FMU states the host did not free
 * are freed before parking (they belonged to the freed instance). */
#define N_PARKED 16

typedef struct {
    fmi2Component inner;
    fmi2CallbackFunctions *inner_cb;
    char *key;
    char *types, *kinds;
    size_t n_vars;
} Parked;

static Parked g_parked[N_PARKED];
static size_t g_n_parked;

/* the parked instance for key, removed from the park, into *out; 0 if none */
static int unpark(const char *key, Parked *out) {
    int found = 0;
    lock();
    for (size_t i = g_n_parked; i-- > 0 && !found;) { /* the most recently parked first */
        if (strcmp(g_parked[i].key, key) == 0) {
            *out = g_parked[i];
            memmove(g_parked + i, g_parked + i + 1, (g_n_parked - i - 1) * sizeof *g_parked);
            g_n_parked--;
            found = 1;
        }
    }
    unlock();
    return found;
}

static void free_parked(Parked *p) {
    INNER(fmi2FreeInstance, FreeFn)(p->inner);
    free(p->inner_cb);
    free(p->key);
    free(p->types);
    free(p->kinds);
}

/* reset s's inner instance and park it; 0 (nothing changed but its states) if it cannot be */
static int park(Shim *s) {
    if (s->fatal || !s->inner || !s->key) return 0;
    for (size_t i = 0; i < s->n_states; i++) {
        fmi2FMUstate st = s->states[i].ptr;
        INNER(fmi2FreeFMUstate, fmi2Status(*)(fmi2Component, fmi2FMUstate *))(s->inner, &st);
    }
    s->n_states = 0;
    s->inner_cb->componentEnvironment = NULL; /* shim_logger drops what the reset logs */
    if (INNER(fmi2Reset, fmi2Status(*)(fmi2Component))(s->inner) > fmi2Warning) return 0;
    Parked p = {s->inner, s->inner_cb, s->key, s->types, s->kinds, s->n_vars}, evicted = {0};
    lock();
    if (g_n_parked == N_PARKED) {
        evicted = g_parked[0];
        memmove(g_parked, g_parked + 1, (N_PARKED - 1) * sizeof *g_parked);
        g_n_parked--;
    }
    g_parked[g_n_parked++] = p;
    unlock();
    if (evicted.inner) free_parked(&evicted); /* outside the lock: it takes the GIL */
    s->inner = NULL;
    s->inner_cb = NULL;
    s->key = NULL;
    s->types = s->kinds = NULL;
    return 1;
}

/* the key of an instance: what a parked one must have been instantiated with */
static char *instance_key(unsigned long long script_hash, fmi2String guid, const char *where, fmi2Boolean visible) {
    const char *g = guid ? guid : "";
    size_t n = strlen(g) + strlen(where) + 40;
    char *key = malloc(n);
    if (key) snprintf(key, n, "%016llx %d %s %s", script_hash, visible != 0, g, where);
    return key;
}

static void free_shim(Shim *s) {
    free(s->inner_cb);
    free(s->key);
    free(s->name);
    free(s->types);
    free(s->kinds);
    free(s->states);
    free_log_categories(s);
    free(s);
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    char msg[1800], dir[PATH_MAX_LEN], location[3 * PATH_MAX_LEN];
    unsigned long long script_hash = 0;
    Shim pending = {0}; /* logs through the host's logger before the instance exists */
    pending.cb = cb;
    pending.name = (char *)(name ? name : "");
    if (!cb || !cb->logger) {
        report("fmi2Instantiate", "no callback functions or no logger (FMI 2.0 requires a logger)");
        return NULL;
    }
    if (!name || !resources) {
        shim_log(&pending, fmi2Error, name ? "fmi2Instantiate: no resource location (fmuResourceLocation is null)"
                                           : "fmi2Instantiate: no instance name (instanceName is null)");
        return NULL;
    }
    if (type != fmi2CoSimulation) {
        shim_log(&pending, fmi2Error, "fmi2Instantiate: this FMU supports co-simulation only (fmuType must be fmi2CoSimulation)");
        return NULL;
    }
    if (g_exiting) {
        report("fmi2Instantiate", "the process is exiting");
        return NULL;
    }
    if (!load_inner(msg, sizeof msg)) {
        char text[sizeof msg + 100];
        snprintf(text, sizeof text, "cannot load %s beside this FMU's binary: %s", INNER_NAME, msg);
        shim_log(&pending, fmi2Fatal, text);
        return NULL;
    }
    if (!resource_dir(resources, dir, sizeof dir)) {
        shim_log(&pending, fmi2Error, "fmi2Instantiate: the resource location is empty or too long");
        return NULL;
    }
    if (!check_slave_script(dir, msg, sizeof msg, &script_hash)) {
        char text[sizeof msg + 40];
        snprintf(text, sizeof text, "fmi2Instantiate refused: %s", msg);
        shim_log(&pending, fmi2Error, text);
        return NULL;
    }
    const char *where = pythonfmu_location(dir, location, sizeof location) ? location : resources;
    Shim *s = calloc(1, sizeof(Shim));
    if (!s || !(s->name = strdup(name)) || !(s->key = instance_key(script_hash, guid, where, visible))) {
        if (s) free_shim(s);
        shim_log(&pending, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    s->cb = cb;
    s->log_on = logging != 0;
    Parked p;
    int served = unpark(s->key, &p);
    if (served) {
        s->inner = p.inner;
        s->inner_cb = p.inner_cb;
        s->types = p.types;
        s->kinds = p.kinds;
        s->n_vars = p.n_vars;
        free(p.key);
    } else if (!(s->inner_cb = malloc(sizeof *s->inner_cb))) {
        free_shim(s);
        shim_log(&pending, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    *s->inner_cb = *cb; /* the host's callbacks, pythonfmu's messages through shim_logger */
    s->inner_cb->logger = shim_logger;
    s->inner_cb->componentEnvironment = s;
    if (!served) {
        /* pythonfmu always logs (to shim_logger, which applies the host's choice) */
        s->inner = INNER(fmi2Instantiate, InstantiateFn)(name, type, guid, where, s->inner_cb, visible, 1);
        if (!s->inner) {
            free_shim(s);
            return NULL;
        }
        load_variables(s, dir);
    }
    s->mode = MODE_INSTANTIATED;
    s->last_time = NAN;
    if (!register_live(s)) {
        INNER(fmi2FreeInstance, FreeFn)(s->inner);
        shim_log(&pending, fmi2Error, "fmi2Instantiate: out of memory");
        free_shim(s);
        return NULL;
    }
    return s;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    static int told_exiting;
    if (!c) return; /* freeing nothing is allowed */
    if (!unregister_live(c)) {
        live(c, "fmi2FreeInstance"); /* reports it */
        return;
    }
    Shim *s = c;
    if (g_exiting) {
        /* the Python state is released: pythonfmu's destructor would run Python code */
        if (!told_exiting) report("fmi2FreeInstance", "the process is exiting; the instance is left to the OS");
        told_exiting = 1;
        s->inner_cb = NULL; /* pythonfmu's instance keeps the pointer */
    } else if (s->inner && !park(s)) {
        INNER(fmi2FreeInstance, FreeFn)(s->inner);
    }
    free_shim(s);
}

/* forward with a guard and a mode check; ARGS are the arguments after the component */
#define FORWARD(fn, allow, modes, PARAMS, ARGS)                         \
    EXPORT fmi2Status fn PARAMS {                                       \
        GUARD(#fn, allow);                                              \
        if (!mode_ok(s, #fn, modes)) return fmi2Error;                  \
        return track(s, INNER(fn, fmi2Status(*) PARAMS) ARGS);          \
    }

/* getters and setters: also check the value references; T is the type letter */
#define ACCESS(fn, allow, modes, T, setting, VTYPE)                                                  \
    EXPORT fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, VTYPE v) {      \
        GUARD(#fn, allow);                                                                          \
        if (!mode_ok(s, #fn, modes) || !check_refs(s, #fn, vr, n, v, T, setting)) return fmi2Error; \
        return track(s, INNER(fn, fmi2Status(*)(fmi2Component, const fmi2ValueReference[], size_t, VTYPE))( \
                            s->inner, vr, n, v));                                                   \
    }

/* the host's choice is kept here (shim_logger applies it); pythonfmu keeps logging everything */
EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    GUARD("fmi2SetDebugLogging", 1);
    if (n > 0 && !cat) {
        shim_log(s, fmi2Error, "fmi2SetDebugLogging: nCategories > 0 but no categories");
        return fmi2Error;
    }
    char **copy = n ? calloc(n, sizeof(char *)) : NULL;
    if (n && !copy) {
        shim_log(s, fmi2Error, "fmi2SetDebugLogging: out of memory");
        return fmi2Error;
    }
    for (size_t i = 0; i < n; i++) {
        if (!(copy[i] = strdup(cat[i] ? cat[i] : ""))) {
            for (size_t j = 0; j < i; j++) free(copy[j]);
            free(copy);
            shim_log(s, fmi2Error, "fmi2SetDebugLogging: out of memory");
            return fmi2Error;
        }
    }
    free_log_categories(s);
    s->log_categories = copy;
    s->n_log_categories = n;
    s->log_on = on != 0;
    return fmi2OK;
}
ACCESS(fmi2GetReal, 1, ANY, 'R', 0, fmi2Real *)
ACCESS(fmi2GetInteger, 1, ANY, 'I', 0, fmi2Integer *)
ACCESS(fmi2GetBoolean, 1, ANY, 'B', 0, fmi2Boolean *)
ACCESS(fmi2GetString, 1, ANY, 'S', 0, fmi2String *)
ACCESS(fmi2SetReal, 0, LIVE, 'R', 1, const fmi2Real *)
ACCESS(fmi2SetInteger, 0, LIVE, 'I', 1, const fmi2Integer *)
ACCESS(fmi2SetBoolean, 0, LIVE, 'B', 1, const fmi2Boolean *)
ACCESS(fmi2SetString, 0, LIVE, 'S', 1, const fmi2String *)
FORWARD(fmi2GetDirectionalDerivative, 0, (1 << MODE_INIT) | (1 << MODE_STEPPING), (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]), (s->inner, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives, 0, (1 << MODE_INIT) | (1 << MODE_STEPPING), (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]), (s->inner, vr, n, o, v))
FORWARD(fmi2GetRealOutputDerivatives, 1, (1 << MODE_STEPPING) | (1 << MODE_TERMINATED), (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]), (s->inner, vr, n, o, v))
FORWARD(fmi2CancelStep, 0, 1 << MODE_STEPPING, (fmi2Component c), (s->inner))
FORWARD(fmi2GetStatus, 1, ANY, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (s->inner, k, v))
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    GUARD("fmi2GetRealStatus", 1);
    if (k == fmi2LastSuccessfulTime && v) {
        *v = s->last_time;
        return fmi2OK;
    }
    return track(s, INNER(fmi2GetRealStatus, fmi2Status(*)(fmi2Component, const fmi2StatusKind, fmi2Real *))(s->inner, k, v));
}
FORWARD(fmi2GetIntegerStatus, 1, ANY, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (s->inner, k, v))
EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    GUARD("fmi2GetBooleanStatus", 1);
    if (k == fmi2Terminated && v) {
        *v = s->terminated;
        return fmi2OK;
    }
    return track(s, INNER(fmi2GetBooleanStatus, fmi2Status(*)(fmi2Component, const fmi2StatusKind, fmi2Boolean *))(s->inner, k, v));
}
FORWARD(fmi2GetStringStatus, 1, ANY, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (s->inner, k, v))

/* a forwarded call that moves the state machine from one mode (bit set) to mode `to` */
#define TRANSITION(fn, allow, modes, to, PARAMS, ARGS)                  \
    EXPORT fmi2Status fn PARAMS {                                       \
        GUARD(#fn, allow);                                              \
        if (!mode_ok(s, #fn, modes)) return fmi2Error;                  \
        fmi2Status st = track(s, INNER(fn, fmi2Status(*) PARAMS) ARGS); \
        if (st <= fmi2Warning) s->mode = (to);                          \
        return st;                                                      \
    }

TRANSITION(fmi2SetupExperiment, 0, 1 << MODE_INSTANTIATED, MODE_INSTANTIATED, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1), (s->inner, td, tol, t0, sd, t1))
TRANSITION(fmi2EnterInitializationMode, 0, 1 << MODE_INSTANTIATED, MODE_INIT, (fmi2Component c), (s->inner))
TRANSITION(fmi2Terminate, 1, (1 << MODE_INIT) | (1 << MODE_STEPPING), MODE_TERMINATED, (fmi2Component c), (s->inner))

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD("fmi2ExitInitializationMode", 0);
    if (!mode_ok(s, "fmi2ExitInitializationMode", 1 << MODE_INIT)) return fmi2Error;
    fmi2Status st = slave_verdict(s, INNER(fmi2ExitInitializationMode, fmi2Status(*)(fmi2Component))(s->inner));
    if (st <= fmi2Discard) s->mode = MODE_STEPPING;
    return st;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior) {
    GUARD("fmi2DoStep", 0);
    if (!mode_ok(s, "fmi2DoStep", 1 << MODE_STEPPING)) return fmi2Error;
    fmi2Status st = INNER(fmi2DoStep, fmi2Status(*)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean))(s->inner, t, h,
                                                                                                 no_set_prior);
    if (st == fmi2OK) {
        s->last_time = t + h;
    } else if (st == fmi2Discard) { /* pythonfmu: the step did not advance, and the slave wants to stop */
        s->last_time = t;
        s->terminated = 1;
    }
    return slave_verdict(s, st);
}

/* a reset or a restored state clears an error (not a fatal: that instance is gone) */
EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    Shim *s = live(c, "fmi2Reset");
    if (!s) return fmi2Error;
    if (s->fatal) return refuse(s, "fmi2Reset");
    fmi2Status st = INNER(fmi2Reset, fmi2Status(*)(fmi2Component))(s->inner);
    if (st <= fmi2Warning) {
        s->errored = 0;
        s->mode = MODE_INSTANTIATED;
        s->last_time = NAN;
        s->terminated = 0;
    }
    return track(s, st);
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    GUARD("fmi2GetFMUstate", 1);
    if (!state) {
        shim_log(s, fmi2Error, "fmi2GetFMUstate: null pointer for the state");
        return fmi2Error;
    }
    if (*state && !known_state(s, "fmi2GetFMUstate", *state)) return fmi2Error;
    fmi2Status st = track(s, INNER(fmi2GetFMUstate, fmi2Status(*)(fmi2Component, fmi2FMUstate *))(s->inner, state));
    if (st <= fmi2Warning && *state && !remember_state(s, *state, s->mode)) {
        shim_log(s, fmi2Error, "fmi2GetFMUstate: out of memory");
        return track(s, fmi2Error);
    }
    return st;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    GUARD("fmi2SetFMUstate", 1);
    if (!known_state(s, "fmi2SetFMUstate", state)) return fmi2Error;
    int mode = find_state(s, state)->mode;
    int was_errored = s->errored;
    s->errored = 0; /* the slave's verdict on the restored state decides */
    fmi2Status st = slave_verdict(s, INNER(fmi2SetFMUstate, fmi2Status(*)(fmi2Component, fmi2FMUstate))(s->inner, state));
    if (st <= fmi2Warning) {
        s->mode = mode;
    } else if (st == fmi2Error || was_errored) {
        s->errored = 1;
    }
    if (st == fmi2Error)
        shim_log(s, fmi2Error, "fmi2SetFMUstate: after restoring this state the instance is in error "
                               "(a state taken after an error, or one the slave refused)");
    return st;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    GUARD("fmi2FreeFMUstate", 1);
    if (!state || !*state) return fmi2OK; /* freeing nothing is allowed */
    if (!known_state(s, "fmi2FreeFMUstate", *state)) return fmi2Error;
    KnownState *known = find_state(s, *state);
    *known = s->states[--s->n_states];
    return track(s, INNER(fmi2FreeFMUstate, fmi2Status(*)(fmi2Component, fmi2FMUstate *))(s->inner, state));
}

typedef fmi2Status (*StateSizeFn)(fmi2Component, fmi2FMUstate, size_t *);

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *n) {
    GUARD("fmi2SerializedFMUstateSize", 1);
    if (!known_state(s, "fmi2SerializedFMUstateSize", state) || !n) return fmi2Error;
    return track(s, INNER(fmi2SerializedFMUstateSize, StateSizeFn)(s->inner, state, n));
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte b[], size_t n) {
    GUARD("fmi2SerializeFMUstate", 1);
    if (!known_state(s, "fmi2SerializeFMUstate", state)) return fmi2Error;
    if (!b && n) {
        shim_log(s, fmi2Error, "fmi2SerializeFMUstate: null buffer");
        return fmi2Error;
    }
    size_t need = 0;
    if (INNER(fmi2SerializedFMUstateSize, StateSizeFn)(s->inner, state, &need) == fmi2OK && n < need) {
        char msg[200];
        snprintf(msg, sizeof msg, "fmi2SerializeFMUstate: buffer of %zu bytes, the state needs %zu", n, need);
        shim_log(s, fmi2Error, msg);
        return fmi2Error;
    }
    return track(s, INNER(fmi2SerializeFMUstate, fmi2Status(*)(fmi2Component, fmi2FMUstate, fmi2Byte[], size_t))(
                        s->inner, state, b, n));
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *state) {
    GUARD("fmi2DeSerializeFMUstate", 1);
    if ((!b && n) || !state) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: null buffer or state pointer");
        return fmi2Error;
    }
    fmi2Status st = track(s, INNER(fmi2DeSerializeFMUstate, fmi2Status(*)(fmi2Component, const fmi2Byte[], size_t,
                                                                          fmi2FMUstate *))(s->inner, b, n, state));
    /* a deserialized state resumes stepping; the slave checks its content when it is set */
    if (st <= fmi2Warning && *state && !remember_state(s, *state, MODE_STEPPING)) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return track(s, fmi2Error);
    }
    return st;
}

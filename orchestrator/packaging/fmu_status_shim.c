/*
 * FMI 2.0 co-simulation status shim around pythonfmu's export library.
 *
 * pythonfmu turns every Python exception into fmi2Fatal (and drops the Python instance, so a
 * later call would dereference a null object), and a do_step that returns False into
 * fmi2Discard. Our FMUs need fmi2Error for invalid parameters and inputs, and must never let a
 * host crash. This library is the FMU's binary; it loads pythonfmu's library from the same
 * folder (libpythonfmu-export.so) and forwards every call, then:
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
 *     fmi2SetFMUstate (the slave refuses a malformed state).
 * Written for this project; the FMI 2.0 types are declared here to keep it self-contained.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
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

#define EXPORT __attribute__((visibility("default")))
#define STATUS_VR 0
#define SLAVE_ERROR 3

enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEPPING, MODE_TERMINATED };
static const char *MODE_NAMES[] = {"instantiated", "initialization mode", "stepping", "terminated"};

typedef struct {
    fmi2FMUstate ptr;
    int mode; /* the mode the instance was in when the state was taken */
} KnownState;

typedef struct {
    void *lib;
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
} Shim;

static void shim_log(Shim *s, fmi2Status st, const char *msg) {
    if (s && s->cb && s->cb->logger)
        s->cb->logger(s->cb->componentEnvironment, s->name ? s->name : "", st, "logStatusError", "%s", msg);
}

static void *load_inner(void) {
    Dl_info info;
    char path[4096];
    if (!dladdr((void *)&load_inner, &info) || !info.dli_fname) return NULL;
    const char *slash = strrchr(info.dli_fname, '/');
    size_t dir = slash ? (size_t)(slash - info.dli_fname) : 0;
    if (dir + 40 >= sizeof path) return NULL;
    memcpy(path, info.dli_fname, dir);
    strcpy(path + dir, dir ? "/libpythonfmu-export.so" : "libpythonfmu-export.so");
    return dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_DEEPBIND);
}

/* resources/fmi_variables.txt: one line "vr type kind name" per variable (see build.py) */
static void load_variables(Shim *s, const char *resources) {
    char path[4096];
    size_t k = 0;
    if (!resources) return;
    if (strncmp(resources, "file://", 7) == 0) {
        resources += 7;
        if (strncmp(resources, "localhost/", 10) == 0) resources += 9;
    } else if (strncmp(resources, "file:", 5) == 0) {
        resources += 5;
    }
    for (const char *c = resources; *c && k + 1 < sizeof path; c++) { /* percent-decode */
        unsigned int byte;
        if (c[0] == '%' && c[1] && c[2] && sscanf(c + 1, "%2x", &byte) == 1) {
            path[k++] = (char)byte;
            c += 2;
        } else {
            path[k++] = *c;
        }
    }
    path[k] = 0;
    while (k > 0 && path[k - 1] == '/') path[--k] = 0;
    if (k + 40 >= sizeof path) return;
    strcat(path, "/fmi_variables.txt");
    FILE *f = fopen(path, "r");
    if (!f) return;
    size_t cap = 0;
    unsigned long vr;
    char type, kind;
    char line[512];
    while (fgets(line, sizeof line, f)) {
        if (sscanf(line, "%lu %c %c", &vr, &type, &kind) != 3 || vr > 100000) continue;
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
    fclose(f);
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
        (fmi2Status(*)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]))dlsym(s->lib, "fmi2GetInteger");
    if (get && get(s->inner, &vr, 1, &code) == fmi2OK && code == SLAVE_ERROR) return track(s, fmi2Error);
    return st;
}

#define GUARD(s, fn, allow_after_error)                                  \
    if (!(s)) return fmi2Error;                                          \
    if ((s)->fatal || ((s)->errored && !(allow_after_error))) return refuse((s), fn);

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    Shim *s = calloc(1, sizeof(Shim));
    if (!s) return NULL;
    s->cb = cb;
    s->name = strdup(name ? name : "");
    s->lib = load_inner();
    if (!s->lib) {
        char msg[512];
        snprintf(msg, sizeof msg, "cannot load libpythonfmu-export.so beside this FMU's binary: %s", dlerror());
        shim_log(s, fmi2Fatal, msg);
        free(s->name);
        free(s);
        return NULL;
    }
    fmi2Component (*inst)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *, fmi2Boolean,
                          fmi2Boolean) = dlsym(s->lib, "fmi2Instantiate");
    s->inner = inst ? inst(name, type, guid, resources, cb, visible, logging) : NULL;
    if (!s->inner) {
        dlclose(s->lib);
        free(s->name);
        free(s);
        return NULL;
    }
    s->mode = MODE_INSTANTIATED;
    load_variables(s, resources);
    return s;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    Shim *s = c;
    if (!s) return;
    void (*f)(fmi2Component) = dlsym(s->lib, "fmi2FreeInstance");
    if (f && s->inner) f(s->inner);
    dlclose(s->lib);
    free(s->name);
    free(s->types);
    free(s->kinds);
    free(s->states);
    free(s);
}

/* forward with a guard and a mode check; ARGS are the arguments after the component */
#define FORWARD(fn, allow, modes, PARAMS, ARGS)                         \
    EXPORT fmi2Status fn PARAMS {                                       \
        Shim *s = c;                                                    \
        GUARD(s, #fn, allow);                                           \
        if (!mode_ok(s, #fn, modes)) return fmi2Error;                  \
        fmi2Status (*f) PARAMS = dlsym(s->lib, #fn);                    \
        if (!f) return fmi2Error;                                       \
        return track(s, f ARGS);                                        \
    }

/* getters and setters: also check the value references; T is the type letter */
#define ACCESS(fn, allow, modes, T, setting, VTYPE)                                                  \
    EXPORT fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, VTYPE v) {      \
        Shim *s = c;                                                                                \
        GUARD(s, #fn, allow);                                                                       \
        if (!mode_ok(s, #fn, modes) || !check_refs(s, #fn, vr, n, v, T, setting)) return fmi2Error; \
        fmi2Status (*f)(fmi2Component, const fmi2ValueReference[], size_t, VTYPE) = dlsym(s->lib, #fn); \
        if (!f) return fmi2Error;                                                                   \
        return track(s, f(s->inner, vr, n, v));                                                     \
    }

FORWARD(fmi2SetDebugLogging, 1, ANY, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (s->inner, on, n, cat))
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
FORWARD(fmi2GetRealStatus, 1, ANY, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (s->inner, k, v))
FORWARD(fmi2GetIntegerStatus, 1, ANY, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (s->inner, k, v))
FORWARD(fmi2GetBooleanStatus, 1, ANY, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (s->inner, k, v))
FORWARD(fmi2GetStringStatus, 1, ANY, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (s->inner, k, v))

/* a forwarded call that moves the state machine from one mode (bit set) to mode `to` */
#define TRANSITION(fn, allow, modes, to, PARAMS, ARGS)                  \
    EXPORT fmi2Status fn PARAMS {                                       \
        Shim *s = c;                                                    \
        GUARD(s, #fn, allow);                                           \
        if (!mode_ok(s, #fn, modes)) return fmi2Error;                  \
        fmi2Status (*f) PARAMS = dlsym(s->lib, #fn);                    \
        if (!f) return fmi2Error;                                       \
        fmi2Status st = track(s, f ARGS);                               \
        if (st <= fmi2Warning) s->mode = (to);                          \
        return st;                                                      \
    }

TRANSITION(fmi2SetupExperiment, 0, 1 << MODE_INSTANTIATED, MODE_INSTANTIATED, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1), (s->inner, td, tol, t0, sd, t1))
TRANSITION(fmi2EnterInitializationMode, 0, 1 << MODE_INSTANTIATED, MODE_INIT, (fmi2Component c), (s->inner))
TRANSITION(fmi2Terminate, 1, (1 << MODE_INIT) | (1 << MODE_STEPPING), MODE_TERMINATED, (fmi2Component c), (s->inner))

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Shim *s = c;
    GUARD(s, "fmi2ExitInitializationMode", 0);
    if (!mode_ok(s, "fmi2ExitInitializationMode", 1 << MODE_INIT)) return fmi2Error;
    fmi2Status (*f)(fmi2Component) = dlsym(s->lib, "fmi2ExitInitializationMode");
    if (!f) return fmi2Error;
    fmi2Status st = slave_verdict(s, f(s->inner));
    if (st <= fmi2Discard) s->mode = MODE_STEPPING;
    return st;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior) {
    Shim *s = c;
    GUARD(s, "fmi2DoStep", 0);
    if (!mode_ok(s, "fmi2DoStep", 1 << MODE_STEPPING)) return fmi2Error;
    fmi2Status (*f)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) = dlsym(s->lib, "fmi2DoStep");
    if (!f) return fmi2Error;
    return slave_verdict(s, f(s->inner, t, h, no_set_prior));
}

/* a reset or a restored state clears an error (not a fatal: that instance is gone) */
EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    Shim *s = c;
    if (!s) return fmi2Error;
    if (s->fatal) return refuse(s, "fmi2Reset");
    fmi2Status (*f)(fmi2Component) = dlsym(s->lib, "fmi2Reset");
    if (!f) return fmi2Error;
    fmi2Status st = f(s->inner);
    if (st <= fmi2Warning) {
        s->errored = 0;
        s->mode = MODE_INSTANTIATED;
    }
    return track(s, st);
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Shim *s = c;
    GUARD(s, "fmi2GetFMUstate", 1);
    if (!state) {
        shim_log(s, fmi2Error, "fmi2GetFMUstate: null pointer for the state");
        return fmi2Error;
    }
    if (*state && !known_state(s, "fmi2GetFMUstate", *state)) return fmi2Error;
    fmi2Status (*f)(fmi2Component, fmi2FMUstate *) = dlsym(s->lib, "fmi2GetFMUstate");
    if (!f) return fmi2Error;
    fmi2Status st = track(s, f(s->inner, state));
    if (st <= fmi2Warning && *state && !remember_state(s, *state, s->mode)) {
        shim_log(s, fmi2Error, "fmi2GetFMUstate: out of memory");
        return track(s, fmi2Error);
    }
    return st;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Shim *s = c;
    GUARD(s, "fmi2SetFMUstate", 1);
    if (!known_state(s, "fmi2SetFMUstate", state)) return fmi2Error;
    int mode = find_state(s, state)->mode;
    fmi2Status (*f)(fmi2Component, fmi2FMUstate) = dlsym(s->lib, "fmi2SetFMUstate");
    if (!f) return fmi2Error;
    int was_errored = s->errored;
    s->errored = 0; /* the slave's verdict on the restored state decides */
    fmi2Status st = slave_verdict(s, f(s->inner, state));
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
    Shim *s = c;
    GUARD(s, "fmi2FreeFMUstate", 1);
    if (!state || !*state) return fmi2OK; /* freeing nothing is allowed */
    if (!known_state(s, "fmi2FreeFMUstate", *state)) return fmi2Error;
    fmi2Status (*f)(fmi2Component, fmi2FMUstate *) = dlsym(s->lib, "fmi2FreeFMUstate");
    if (!f) return fmi2Error;
    KnownState *known = find_state(s, *state);
    *known = s->states[--s->n_states];
    return track(s, f(s->inner, state));
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *n) {
    Shim *s = c;
    GUARD(s, "fmi2SerializedFMUstateSize", 1);
    if (!known_state(s, "fmi2SerializedFMUstateSize", state) || !n) return fmi2Error;
    fmi2Status (*f)(fmi2Component, fmi2FMUstate, size_t *) = dlsym(s->lib, "fmi2SerializedFMUstateSize");
    if (!f) return fmi2Error;
    return track(s, f(s->inner, state, n));
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte b[], size_t n) {
    Shim *s = c;
    GUARD(s, "fmi2SerializeFMUstate", 1);
    if (!known_state(s, "fmi2SerializeFMUstate", state)) return fmi2Error;
    if (!b && n) {
        shim_log(s, fmi2Error, "fmi2SerializeFMUstate: null buffer");
        return fmi2Error;
    }
    size_t need = 0;
    fmi2Status (*size)(fmi2Component, fmi2FMUstate, size_t *) = dlsym(s->lib, "fmi2SerializedFMUstateSize");
    if (size && size(s->inner, state, &need) == fmi2OK && n < need) {
        char msg[200];
        snprintf(msg, sizeof msg, "fmi2SerializeFMUstate: buffer of %zu bytes, the state needs %zu", n, need);
        shim_log(s, fmi2Error, msg);
        return fmi2Error;
    }
    fmi2Status (*f)(fmi2Component, fmi2FMUstate, fmi2Byte[], size_t) = dlsym(s->lib, "fmi2SerializeFMUstate");
    if (!f) return fmi2Error;
    return track(s, f(s->inner, state, b, n));
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *state) {
    Shim *s = c;
    GUARD(s, "fmi2DeSerializeFMUstate", 1);
    if ((!b && n) || !state) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: null buffer or state pointer");
        return fmi2Error;
    }
    fmi2Status (*f)(fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate *) = dlsym(s->lib, "fmi2DeSerializeFMUstate");
    if (!f) return fmi2Error;
    fmi2Status st = track(s, f(s->inner, b, n, state));
    /* a deserialized state resumes stepping; the slave checks its content when it is set */
    if (st <= fmi2Warning && *state && !remember_state(s, *state, MODE_STEPPING)) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return track(s, fmi2Error);
    }
    return st;
}

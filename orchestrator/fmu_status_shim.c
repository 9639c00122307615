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
 *   - once an instance has returned fmi2Error only getters, fmi2Reset, fmi2SetFMUstate,
 *     fmi2Terminate and fmi2FreeInstance are forwarded; after fmi2Fatal only
 *     fmi2FreeInstance is; other calls return fmi2Error with a logged message.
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

typedef struct {
    void *lib;
    fmi2Component inner;
    const fmi2CallbackFunctions *cb;
    char *name;
    int errored; /* returned fmi2Error: the Python instance is intact */
    int fatal;   /* returned fmi2Fatal: pythonfmu dropped the Python instance */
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
    return s;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    Shim *s = c;
    if (!s) return;
    void (*f)(fmi2Component) = dlsym(s->lib, "fmi2FreeInstance");
    if (f && s->inner) f(s->inner);
    dlclose(s->lib);
    free(s->name);
    free(s);
}

/* forward with a guard; ARGS are the arguments after the component */
#define FORWARD(fn, allow, PARAMS, ARGS)                         \
    EXPORT fmi2Status fn PARAMS {                                       \
        Shim *s = c;                                                    \
        GUARD(s, #fn, allow);                                           \
        fmi2Status (*f) PARAMS = dlsym(s->lib, #fn);                    \
        if (!f) return fmi2Error;                                       \
        return track(s, f ARGS);                                        \
    }

FORWARD(fmi2SetDebugLogging, 1, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (s->inner, on, n, cat))
FORWARD(fmi2SetupExperiment, 0, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1), (s->inner, td, tol, t0, sd, t1))
FORWARD(fmi2EnterInitializationMode, 0, (fmi2Component c), (s->inner))
FORWARD(fmi2Terminate, 1, (fmi2Component c), (s->inner))
FORWARD(fmi2GetReal, 1, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (s->inner, vr, n, v))
FORWARD(fmi2GetInteger, 1, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (s->inner, vr, n, v))
FORWARD(fmi2GetBoolean, 1, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (s->inner, vr, n, v))
FORWARD(fmi2GetString, 1, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (s->inner, vr, n, v))
FORWARD(fmi2SetReal, 0, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]), (s->inner, vr, n, v))
FORWARD(fmi2SetInteger, 0, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), (s->inner, vr, n, v))
FORWARD(fmi2SetBoolean, 0, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), (s->inner, vr, n, v))
FORWARD(fmi2SetString, 0, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]), (s->inner, vr, n, v))
FORWARD(fmi2GetFMUstate, 0, (fmi2Component c, fmi2FMUstate *st), (s->inner, st))
FORWARD(fmi2FreeFMUstate, 1, (fmi2Component c, fmi2FMUstate *st), (s->inner, st))
FORWARD(fmi2SerializedFMUstateSize, 1, (fmi2Component c, fmi2FMUstate st, size_t *n), (s->inner, st, n))
FORWARD(fmi2SerializeFMUstate, 1, (fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n), (s->inner, st, b, n))
FORWARD(fmi2DeSerializeFMUstate, 1, (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *st), (s->inner, b, n, st))
FORWARD(fmi2GetDirectionalDerivative, 0, (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]), (s->inner, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives, 0, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]), (s->inner, vr, n, o, v))
FORWARD(fmi2GetRealOutputDerivatives, 1, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]), (s->inner, vr, n, o, v))
FORWARD(fmi2CancelStep, 0, (fmi2Component c), (s->inner))
FORWARD(fmi2GetStatus, 1, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (s->inner, k, v))
FORWARD(fmi2GetRealStatus, 1, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (s->inner, k, v))
FORWARD(fmi2GetIntegerStatus, 1, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (s->inner, k, v))
FORWARD(fmi2GetBooleanStatus, 1, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (s->inner, k, v))
FORWARD(fmi2GetStringStatus, 1, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (s->inner, k, v))

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Shim *s = c;
    GUARD(s, "fmi2ExitInitializationMode", 0);
    fmi2Status (*f)(fmi2Component) = dlsym(s->lib, "fmi2ExitInitializationMode");
    if (!f) return fmi2Error;
    return slave_verdict(s, f(s->inner));
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior) {
    Shim *s = c;
    GUARD(s, "fmi2DoStep", 0);
    fmi2Status (*f)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) = dlsym(s->lib, "fmi2DoStep");
    if (!f) return fmi2Error;
    return slave_verdict(s, f(s->inner, t, h, no_set_prior));
}

/* a reset or a restored state clears an error (not a fatal: that instance is gone) */
EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    Shim *s = c;
    if (!s) return fmi2Error;
    fmi2Status (*f)(fmi2Component) = dlsym(s->lib, "fmi2Reset");
    if (!f) return fmi2Error;
    fmi2Status st = f(s->inner);
    if (st <= fmi2Warning) s->errored = s->fatal = 0;
    return track(s, st);
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Shim *s = c;
    GUARD(s, "fmi2SetFMUstate", 1);
    fmi2Status (*f)(fmi2Component, fmi2FMUstate) = dlsym(s->lib, "fmi2SetFMUstate");
    if (!f) return fmi2Error;
    fmi2Status st = f(s->inner, state);
    if (st <= fmi2Warning) s->errored = 0;
    return track(s, st);
}

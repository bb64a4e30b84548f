/*
 * Generic FMI 2.0 co-simulation wrapper for kneecosim models.
 *
 * One hand-written file serves every model. The model comes in through two generated files:
 *   kc_model.h     - CasADi-generated kc_init(p) -> x0, kc_step(x, u, p, h) -> x_next and
 *                    kc_output(x, u, p) -> y (dense column vectors; see fmus/codegen.py), and, when
 *                    KC_MULTISTEP_SUBSTEPS > 0, kc_multistep(x, u, p, h) -> (x_next, explicit)
 *   model_config.h - sizes, variable tables indexed by value reference, state names, GUID.
 *
 * Value references: inputs 0..NU-1, outputs NU..NU+NY-1, parameters NU+NY..NV-1.
 * doStep(H) runs n = ceil(H / KC_INTERNAL_STEP - 1e-9) equal substeps of kc_step. A model with a
 * kc_multistep covers each whole group of KC_MULTISTEP_SUBSTEPS substeps with one call of it, unless it
 * flags the group as explicit (or its result is not finite): then that group runs substep by substep.
 * Parameters have variability "fixed": settable until the end of initialization, when the state is
 * set to kc_init(p). Inputs are settable at any time before termination.
 *
 * Failure policy: never abort, never crash. Bad values in fmi2SetReal are refused with fmi2Error and a
 * logger message, and not applied. Before initialization ends the instance stays usable (a parameter may
 * be set again); once stepping, a refused input value puts it into the error mode, as the standard says that
 * after fmi2Error only fmi2Reset, fmi2FreeInstance (or restoring a state) may follow. A state that turns
 * non-finite in a step does the same. In the error mode doStep is refused, naming the first cause, until
 * fmi2SetFMUstate or fmi2Reset.
 * No allocation happens after fmi2Instantiate except for FMU states.
 *
 * Besides the FMI 2.0 functions the library exports kneecosim_step (SetReal + DoStep + GetReal in one call,
 * for importers to whom a foreign call is expensive) and kneecosim_substep_counts (how the substeps ran);
 * see their comments near the end of this file.
 */

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "kc_model.h"
#include "model_config.h"

#define NX KC_N_STATES
#define NU KC_N_INPUTS
#define NY KC_N_OUTPUTS
#define NP KC_N_PARAMETERS
#define NV KC_N_VARIABLES
#define VR_OUTPUT0 (NU)
#define VR_PARAM0 (NU + NY)

typedef enum {
    MODE_INSTANTIATED = 0,
    MODE_INITIALIZATION = 1,
    MODE_STEP = 2,
    MODE_TERMINATED = 3,
    MODE_ERROR = 4
} Mode;

static const char *const mode_names[] = {"instantiated", "initialization", "step", "terminated", "error"};

/* Log categories, in the order of modelDescription.xml's LogCategories. */
enum { CAT_ERROR = 0, CAT_WARNING = 1, CAT_EVENTS = 2, N_CATEGORIES = 3 };
static const char *const category_names[N_CATEGORIES] = {"logStatusError", "logStatusWarning", "logEvents"};

/* Everything an FMU state snapshot holds: restoring it makes the instance continue bit-identically. */
typedef struct {
    double time;
    double x[KC_DIM(NX)];
    double u[KC_DIM(NU)];
    double p[KC_DIM(NP)];
    double y[KC_DIM(NY)];
    int y_valid;      /* y == kc_output(x, u, p) for the current x, u, p */
    int mode;         /* Mode */
    int failed_state; /* index of the state that became non-finite (mode error), else -1 */
    double failed_time;
} ModelData;

#define SNAPSHOT_MAGIC 0x4b435354u /* "KCST" */

typedef struct {
    unsigned magic;
    ModelData d;
} Snapshot;

typedef struct {
    ModelData d;
    double x_next[KC_DIM(NX)];
    /* CasADi work arrays, shared by the three functions (called one at a time). */
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    int mem_init, mem_step, mem_output;
#if KC_MULTISTEP_SUBSTEPS > 0
    int mem_multistep;
#endif
    /* Diagnostics since instantiation (not part of an FMU state): kc_multistep calls whose result was
     * used, and substeps run one by one with kc_step. */
    long long composed_calls, explicit_substeps;
    /* Callbacks, copied at instantiation (the caller's struct need not outlive the call). */
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocate;
    fmi2CallbackFreeMemory release;
    fmi2ComponentEnvironment env;
    char *name;
    int logging_on;
    int category_on[N_CATEGORIES];
    double start_time;
    char msg[1024];
    char refused[512]; /* why the error mode was entered by a refused input ("" otherwise) */
} Instance;

/* ------------------------------------------------------------------------------------------------ */
/* Logging                                                                                          */

/* Errors are always reported (a bare fmi2Error tells the user nothing); warnings and events only when
 * debug logging is on for their category. The message is formatted here and passed without extra
 * arguments, because many importers (fmpy among them) hand the string on as it is. */
static void log_msg(Instance *c, fmi2Status status, int category, const char *fmt, ...) {
    va_list ap;
    if (c == NULL || c->logger == NULL) return;
    if (status < fmi2Error && !(c->logging_on && c->category_on[category])) return;
    va_start(ap, fmt);
    vsnprintf(c->msg, sizeof c->msg, fmt, ap);
    va_end(ap);
    c->logger(c->env, c->name, status, category_names[category], c->msg);
}

static fmi2Status fail(Instance *c, const char *fmt, ...) {
    va_list ap;
    if (c == NULL || c->logger == NULL) return fmi2Error;
    va_start(ap, fmt);
    vsnprintf(c->msg, sizeof c->msg, fmt, ap);
    va_end(ap);
    c->logger(c->env, c->name, fmi2Error, category_names[CAT_ERROR], c->msg);
    return fmi2Error;
}

/* ------------------------------------------------------------------------------------------------ */
/* Model evaluation                                                                                 */

static int eval_init(Instance *c) {
    c->arg[0] = c->d.p;
    c->res[0] = c->d.x;
    return kc_init(c->arg, c->res, c->iw, c->w, c->mem_init);
}

static int eval_output(Instance *c) {
    c->arg[0] = c->d.x;
    c->arg[1] = c->d.u;
    c->arg[2] = c->d.p;
    c->res[0] = c->d.y;
    return kc_output(c->arg, c->res, c->iw, c->w, c->mem_output);
}

static int first_nonfinite(const double *v, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i])) return i;
    return -1;
}

/* Before the end of initialization the state follows the parameters: x = init(p). */
static fmi2Status refresh_outputs(Instance *c) {
    if (c->d.y_valid) return fmi2OK;
    if (c->d.mode == MODE_INSTANTIATED || c->d.mode == MODE_INITIALIZATION) {
        if (eval_init(c)) return fail(c, "the model's init function failed");
    }
    if (eval_output(c)) return fail(c, "the model's output function failed at t = %.17g s", c->d.time);
    c->d.y_valid = 1;
    return fmi2OK;
}

static void set_start_values(Instance *c) {
    int i;
    memset(&c->d, 0, sizeof c->d);
    for (i = 0; i < NU; i++) c->d.u[i] = kc_variable_start[i];
    for (i = 0; i < NP; i++) c->d.p[i] = kc_variable_start[VR_PARAM0 + i];
    c->d.mode = MODE_INSTANTIATED;
    c->d.failed_state = -1;
    c->d.failed_time = 0.0;
    c->d.time = 0.0;
    c->d.y_valid = 0;
}

/* ------------------------------------------------------------------------------------------------ */
/* Common functions                                                                                 */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Instance *c = (Instance *)comp;
    size_t i;
    int k, found;
    if (c == NULL) return fmi2Error;
    c->logging_on = loggingOn ? 1 : 0;
    if (nCategories == 0) {
        for (k = 0; k < N_CATEGORIES; k++) c->category_on[k] = c->logging_on;
        return fmi2OK;
    }
    for (k = 0; k < N_CATEGORIES; k++) c->category_on[k] = 0;
    for (i = 0; i < nCategories; i++) {
        found = 0;
        for (k = 0; k < N_CATEGORIES; k++) {
            if (categories[i] != NULL && strcmp(categories[i], category_names[k]) == 0) {
                c->category_on[k] = c->logging_on;
                found = 1;
            }
        }
        if (!found)
            return fail(c, "fmi2SetDebugLogging: unknown log category '%s'; allowed: %s, %s, %s",
                        categories[i] ? categories[i] : "(null)", category_names[0], category_names[1],
                        category_names[2]);
    }
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance *c;
    Instance tmp; /* lets the error path use the logger before anything is allocated */
    casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0, a, r, iw, w;
    int k;
    size_t len;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL) return NULL;
    memset(&tmp, 0, sizeof tmp);
    tmp.logger = functions->logger;
    tmp.env = functions->componentEnvironment;
    tmp.name = (char *)(instanceName ? instanceName : "?");
    if (functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        fail(&tmp, "fmi2Instantiate: allocateMemory and freeMemory callbacks are required");
        return NULL;
    }
    if (instanceName == NULL || instanceName[0] == '\0') {
        fail(&tmp, "fmi2Instantiate: the instance name must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        fail(&tmp, "fmi2Instantiate: %s supports co-simulation only (fmuType %d requested)", KC_MODEL_NAME,
             (int)fmuType);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, KC_GUID) != 0) {
        fail(&tmp, "fmi2Instantiate: GUID %s does not match this binary of %s (%s)",
             fmuGUID ? fmuGUID : "(null)", KC_MODEL_NAME, KC_GUID);
        return NULL;
    }

    c = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (c == NULL) {
        fail(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    c->logger = functions->logger;
    c->allocate = functions->allocateMemory;
    c->release = functions->freeMemory;
    c->env = functions->componentEnvironment;
    len = strlen(instanceName);
    c->name = (char *)c->allocate(len + 1, 1);

    kc_init_work(&a, &r, &iw, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (iw > sz_iw) sz_iw = iw;
    if (w > sz_w) sz_w = w;
    kc_step_work(&a, &r, &iw, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (iw > sz_iw) sz_iw = iw;
    if (w > sz_w) sz_w = w;
    kc_output_work(&a, &r, &iw, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (iw > sz_iw) sz_iw = iw;
    if (w > sz_w) sz_w = w;
#if KC_MULTISTEP_SUBSTEPS > 0
    kc_multistep_work(&a, &r, &iw, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (iw > sz_iw) sz_iw = iw;
    if (w > sz_w) sz_w = w;
#endif
    /* +1: never ask the allocator for zero bytes (it may return NULL for that). */
    c->arg = (const casadi_real **)c->allocate((size_t)sz_arg + 1, sizeof(casadi_real *));
    c->res = (casadi_real **)c->allocate((size_t)sz_res + 1, sizeof(casadi_real *));
    c->iw = (casadi_int *)c->allocate((size_t)sz_iw + 1, sizeof(casadi_int));
    c->w = (casadi_real *)c->allocate((size_t)sz_w + 1, sizeof(casadi_real));
    if (c->name == NULL || c->arg == NULL || c->res == NULL || c->iw == NULL || c->w == NULL) {
        fail(&tmp, "fmi2Instantiate: out of memory");
        if (c->name) c->release(c->name);
        if (c->arg) c->release((void *)c->arg);
        if (c->res) c->release(c->res);
        if (c->iw) c->release(c->iw);
        if (c->w) c->release(c->w);
        c->release(c);
        return NULL;
    }
    memcpy(c->name, instanceName, len + 1);

    kc_init_incref();
    kc_step_incref();
    kc_output_incref();
    c->mem_init = kc_init_checkout();
    c->mem_step = kc_step_checkout();
    c->mem_output = kc_output_checkout();
#if KC_MULTISTEP_SUBSTEPS > 0
    kc_multistep_incref();
    c->mem_multistep = kc_multistep_checkout();
#endif
    c->composed_calls = 0;
    c->explicit_substeps = 0;

    c->logging_on = loggingOn ? 1 : 0;
    for (k = 0; k < N_CATEGORIES; k++) c->category_on[k] = c->logging_on;
    set_start_values(c);
    log_msg(c, fmi2OK, CAT_EVENTS, "instantiated %s (%d states, %d variables)", KC_MODEL_NAME, NX, NV);
    return (fmi2Component)c;
}

void fmi2FreeInstance(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    if (c == NULL) return;
    kc_init_release(c->mem_init);
    kc_step_release(c->mem_step);
    kc_output_release(c->mem_output);
    kc_init_decref();
    kc_step_decref();
    kc_output_decref();
#if KC_MULTISTEP_SUBSTEPS > 0
    kc_multistep_release(c->mem_multistep);
    kc_multistep_decref();
#endif
    c->release((void *)c->arg);
    c->release(c->res);
    c->release(c->iw);
    c->release(c->w);
    c->release(c->name);
    c->release(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *c = (Instance *)comp;
    (void)toleranceDefined; /* fixed-step model: no tolerance to honour */
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_INSTANTIATED)
        return fail(c, "fmi2SetupExperiment: only allowed after instantiation (mode is %s)",
                    mode_names[c->d.mode]);
    if (!isfinite(startTime)) return fail(c, "fmi2SetupExperiment: start time %g is not finite", startTime);
    c->start_time = startTime;
    c->d.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_INSTANTIATED)
        return fail(c, "fmi2EnterInitializationMode: not allowed in mode %s", mode_names[c->d.mode]);
    c->d.mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    int i;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_INITIALIZATION)
        return fail(c, "fmi2ExitInitializationMode: not allowed in mode %s", mode_names[c->d.mode]);
    if (eval_init(c)) {
        c->d.mode = MODE_ERROR;
        return fail(c, "fmi2ExitInitializationMode: the model's init function failed");
    }
    i = first_nonfinite(c->d.x, NX);
    if (i >= 0) {
        c->d.mode = MODE_ERROR;
        c->d.failed_state = i;
        c->d.failed_time = c->d.time;
        return fail(c, "fmi2ExitInitializationMode: initial state '%s' is %g (non-finite) at t = %.17g s; "
                       "check the parameters",
                    kc_state_names[i], c->d.x[i], c->d.time);
    }
    c->d.mode = MODE_STEP;
    c->d.y_valid = 0;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_STEP && c->d.mode != MODE_ERROR)
        return fail(c, "fmi2Terminate: not allowed in mode %s", mode_names[c->d.mode]);
    c->d.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    if (c == NULL) return fmi2Error;
    set_start_values(c);
    c->start_time = 0.0;
    c->refused[0] = '\0';
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                       */

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *c = (Instance *)comp;
    fmi2Status status = fmi2OK;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (vr == NULL || value == NULL) return fail(c, "fmi2GetReal: NULL array with nvr = %zu", nvr);
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        if (r < VR_OUTPUT0) {
            value[i] = c->d.u[r];
        } else if (r < VR_PARAM0) {
            if (!c->d.y_valid && refresh_outputs(c) != fmi2OK) return fmi2Error;
            value[i] = c->d.y[r - VR_OUTPUT0];
        } else if (r < NV) {
            value[i] = c->d.p[r - VR_PARAM0];
        } else {
            status = fail(c, "fmi2GetReal: no Real variable has value reference %u (%s has 0..%d)",
                          (unsigned)r, KC_MODEL_NAME, NV - 1);
        }
    }
    return status;
}

/* Checks one value for fmi2SetReal: returns 1 when it may be applied. */
static int admissible(Instance *c, fmi2ValueReference r, double v) {
    const char *name;
    if (r >= NV) {
        fail(c, "fmi2SetReal: no Real variable has value reference %u (%s has 0..%d)", (unsigned)r,
             KC_MODEL_NAME, NV - 1);
        return 0;
    }
    name = kc_variable_names[r];
    if (r >= VR_OUTPUT0 && r < VR_PARAM0) {
        fail(c, "fmi2SetReal: '%s' is an output and cannot be set", name);
        return 0;
    }
    if (r >= VR_PARAM0 && c->d.mode != MODE_INSTANTIATED && c->d.mode != MODE_INITIALIZATION) {
        fail(c, "fmi2SetReal: parameter '%s' is fixed: settable only before the end of initialization "
                "(mode is %s); value %g not applied",
             name, mode_names[c->d.mode], v);
        return 0;
    }
    if (!isfinite(v)) {
        fail(c, "fmi2SetReal: %s '%s' (value reference %u): value %g is not finite; not applied",
             r < VR_OUTPUT0 ? "input" : "parameter", name, (unsigned)r, v);
        return 0;
    }
    if (v < kc_variable_min[r] || v > kc_variable_max[r]) {
        fail(c, "fmi2SetReal: %s '%s' (value reference %u): value %.17g is outside the allowed range "
                "[%.17g, %.17g]; not applied",
             r < VR_OUTPUT0 ? "input" : "parameter", name, (unsigned)r, v, kc_variable_min[r],
             kc_variable_max[r]);
        return 0;
    }
    return 1;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance *c = (Instance *)comp;
    fmi2Status status = fmi2OK;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (vr == NULL || value == NULL) return fail(c, "fmi2SetReal: NULL array with nvr = %zu", nvr);
    if (c->d.mode == MODE_TERMINATED || c->d.mode == MODE_ERROR)
        return fail(c, "fmi2SetReal: not allowed in mode %s", mode_names[c->d.mode]);
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        if (!admissible(c, r, value[i])) {
            status = fmi2Error;
            if (c->d.mode == MODE_STEP && r < VR_OUTPUT0) {
                /* a refused input value (not a misuse of the API, which leaves the instance as it was);
                 * admissible() has logged the reason into c->msg */
                snprintf(c->refused, sizeof c->refused, "%s", c->logger != NULL ? c->msg : "value not admissible");
                c->d.mode = MODE_ERROR;
                c->d.failed_state = -1;
                c->d.failed_time = c->d.time;
                break;
            }
            continue;
        }
        if (r < VR_OUTPUT0)
            c->d.u[r] = value[i];
        else
            c->d.p[r - VR_PARAM0] = value[i];
        c->d.y_valid = 0;
    }
    return status;
}

static fmi2Status no_variables_of_type(Instance *c, const char *function, const char *type,
                                       const fmi2ValueReference vr[], size_t nvr) {
    if (c == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    return fail(c, "%s: no %s variable has value reference %u (%s has only Real variables)", function, type,
                vr ? (unsigned)vr[0] : 0u, KC_MODEL_NAME);
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)value;
    return no_variables_of_type((Instance *)comp, "fmi2GetInteger", "Integer", vr, nvr);
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)value;
    return no_variables_of_type((Instance *)comp, "fmi2GetBoolean", "Boolean", vr, nvr);
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)value;
    return no_variables_of_type((Instance *)comp, "fmi2GetString", "String", vr, nvr);
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    (void)value;
    return no_variables_of_type((Instance *)comp, "fmi2SetInteger", "Integer", vr, nvr);
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)value;
    return no_variables_of_type((Instance *)comp, "fmi2SetBoolean", "Boolean", vr, nvr);
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)value;
    return no_variables_of_type((Instance *)comp, "fmi2SetString", "String", vr, nvr);
}

/* ------------------------------------------------------------------------------------------------ */
/* FMU state                                                                                        */

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)comp;
    Snapshot *s;
    if (c == NULL) return fmi2Error;
    if (FMUstate == NULL) return fail(c, "fmi2GetFMUstate: NULL state pointer");
    s = (Snapshot *)*FMUstate;
    if (s == NULL) {
        s = (Snapshot *)c->allocate(1, sizeof(Snapshot));
        if (s == NULL) return fail(c, "fmi2GetFMUstate: out of memory");
    } else if (s->magic != SNAPSHOT_MAGIC) {
        return fail(c, "fmi2GetFMUstate: the state to overwrite is not an FMU state of %s", KC_MODEL_NAME);
    }
    s->magic = SNAPSHOT_MAGIC;
    s->d = c->d;
    *FMUstate = (fmi2FMUstate)s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    Instance *c = (Instance *)comp;
    const Snapshot *s = (const Snapshot *)FMUstate;
    if (c == NULL) return fmi2Error;
    if (s == NULL || s->magic != SNAPSHOT_MAGIC)
        return fail(c, "fmi2SetFMUstate: not an FMU state of %s", KC_MODEL_NAME);
    c->d = s->d;
    c->refused[0] = '\0';
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)comp;
    Snapshot *s;
    if (c == NULL) return fmi2Error;
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    s = (Snapshot *)*FMUstate;
    if (s->magic != SNAPSHOT_MAGIC) return fail(c, "fmi2FreeFMUstate: not an FMU state of %s", KC_MODEL_NAME);
    s->magic = 0; /* a second free of the same pointer is then caught instead of corrupting the heap */
    c->release(s);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialized layout (native byte order, this binary only):
 *   8 bytes magic, KC_GUID (without terminator), 4 x int32 sizes (NX, NU, NY, NP),
 *   doubles time, failed_time, x[NX], u[NU], p[NP], y[NY], then int32 y_valid, mode, failed_state. */
static const char serial_magic[8] = {'K', 'C', 'F', 'M', 'U', 'S', 'T', '1'};
#define GUID_LEN (sizeof(KC_GUID) - 1)
#define SERIAL_SIZE \
    (8 + GUID_LEN + 4 * sizeof(int) + (2 + (size_t)NX + NU + NP + NY) * sizeof(double) + 3 * sizeof(int))

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size) {
    Instance *c = (Instance *)comp;
    const Snapshot *s = (const Snapshot *)FMUstate;
    if (c == NULL) return fmi2Error;
    if (s == NULL || s->magic != SNAPSHOT_MAGIC)
        return fail(c, "fmi2SerializedFMUstateSize: not an FMU state of %s", KC_MODEL_NAME);
    if (size == NULL) return fail(c, "fmi2SerializedFMUstateSize: NULL size pointer");
    *size = SERIAL_SIZE;
    return fmi2OK;
}

static unsigned char *put(unsigned char *dst, const void *src, size_t n) {
    if (n) memcpy(dst, src, n);
    return dst + n;
}

static const unsigned char *get(const unsigned char *src, void *dst, size_t n) {
    if (n) memcpy(dst, src, n);
    return src + n;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    Instance *c = (Instance *)comp;
    const Snapshot *s = (const Snapshot *)FMUstate;
    unsigned char *b = (unsigned char *)serializedState;
    int sizes[4] = {NX, NU, NY, NP};
    int tail[3];
    if (c == NULL) return fmi2Error;
    if (s == NULL || s->magic != SNAPSHOT_MAGIC)
        return fail(c, "fmi2SerializeFMUstate: not an FMU state of %s", KC_MODEL_NAME);
    if (b == NULL || size < SERIAL_SIZE)
        return fail(c, "fmi2SerializeFMUstate: buffer of %zu bytes is too small (need %zu)", size,
                    (size_t)SERIAL_SIZE);
    tail[0] = s->d.y_valid;
    tail[1] = s->d.mode;
    tail[2] = s->d.failed_state;
    b = put(b, serial_magic, 8);
    b = put(b, KC_GUID, GUID_LEN);
    b = put(b, sizes, sizeof sizes);
    b = put(b, &s->d.time, sizeof(double));
    b = put(b, &s->d.failed_time, sizeof(double));
    b = put(b, s->d.x, NX * sizeof(double));
    b = put(b, s->d.u, NU * sizeof(double));
    b = put(b, s->d.p, NP * sizeof(double));
    b = put(b, s->d.y, NY * sizeof(double));
    put(b, tail, sizeof tail);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)comp;
    const unsigned char *b = (const unsigned char *)serializedState;
    int sizes[4], tail[3];
    const int want[4] = {NX, NU, NY, NP};
    Snapshot *s;
    ModelData d;
    int k;
    if (c == NULL) return fmi2Error;
    if (FMUstate == NULL) return fail(c, "fmi2DeSerializeFMUstate: NULL state pointer");
    if (b == NULL || size != SERIAL_SIZE)
        return fail(c, "fmi2DeSerializeFMUstate: %zu bytes given; a serialized state of %s has %zu", size,
                    KC_MODEL_NAME, (size_t)SERIAL_SIZE);
    if (memcmp(b, serial_magic, 8) != 0)
        return fail(c, "fmi2DeSerializeFMUstate: the bytes are not a serialized kneecosim FMU state");
    b += 8;
    if (memcmp(b, KC_GUID, GUID_LEN) != 0)
        return fail(c, "fmi2DeSerializeFMUstate: the state was serialized by another model or build "
                       "(GUID differs from %s of %s)",
                    KC_GUID, KC_MODEL_NAME);
    b += GUID_LEN;
    b = get(b, sizes, sizeof sizes);
    for (k = 0; k < 4; k++)
        if (sizes[k] != want[k])
            return fail(c, "fmi2DeSerializeFMUstate: size %d of the serialized state is %d, expected %d", k,
                        sizes[k], want[k]);
    memset(&d, 0, sizeof d);
    b = get(b, &d.time, sizeof(double));
    b = get(b, &d.failed_time, sizeof(double));
    b = get(b, d.x, NX * sizeof(double));
    b = get(b, d.u, NU * sizeof(double));
    b = get(b, d.p, NP * sizeof(double));
    b = get(b, d.y, NY * sizeof(double));
    get(b, tail, sizeof tail);
    if (tail[1] < MODE_INSTANTIATED || tail[1] > MODE_ERROR || tail[2] < -1 || tail[2] >= (NX > 0 ? NX : 1))
        return fail(c, "fmi2DeSerializeFMUstate: corrupt state (mode %d, failed state %d)", tail[1], tail[2]);
    d.y_valid = tail[0] ? 1 : 0;
    d.mode = tail[1];
    d.failed_state = tail[2];
    s = (Snapshot *)*FMUstate;
    if (s == NULL) {
        s = (Snapshot *)c->allocate(1, sizeof(Snapshot));
        if (s == NULL) return fail(c, "fmi2DeSerializeFMUstate: out of memory");
    } else if (s->magic != SNAPSHOT_MAGIC) {
        return fail(c, "fmi2DeSerializeFMUstate: the state to overwrite is not an FMU state of %s",
                    KC_MODEL_NAME);
    }
    s->magic = SNAPSHOT_MAGIC;
    s->d = d;
    *FMUstate = (fmi2FMUstate)s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return fail((Instance *)comp, "fmi2GetDirectionalDerivative: not provided by %s "
                                  "(providesDirectionalDerivative=false)",
                KC_MODEL_NAME);
}

/* ------------------------------------------------------------------------------------------------ */
/* Co-simulation                                                                                    */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return fail((Instance *)comp, "fmi2SetRealInputDerivatives: %s cannot interpolate inputs "
                                  "(canInterpolateInputs=false)",
                KC_MODEL_NAME);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return fail((Instance *)comp, "fmi2GetRealOutputDerivatives: %s provides no output derivatives "
                                  "(maxOutputDerivativeOrder=0)",
                KC_MODEL_NAME);
}

/* Substep k (0-based, of n in the step of size n h from t0) with kc_step. On failure the instance enters the
 * error mode and fmi2Error is returned, with x left at the last finite state. */
static fmi2Status explicit_substep(Instance *c, double t0, double h, long k, long n) {
    int i;
    c->arg[0] = c->d.x;
    c->arg[1] = c->d.u;
    c->arg[2] = c->d.p;
    c->arg[3] = &h;
    c->res[0] = c->x_next;
    if (kc_step(c->arg, c->res, c->iw, c->w, c->mem_step)) {
        c->d.mode = MODE_ERROR;
        c->d.failed_state = -1;
        return fail(c, "fmi2DoStep: the model's step function failed at t = %.17g s", t0 + k * h);
    }
    i = first_nonfinite(c->x_next, NX);
    if (i >= 0) {
        /* x keeps the last finite state, so outputs and a post-mortem stay meaningful. */
        c->d.mode = MODE_ERROR;
        c->d.failed_state = i;
        c->d.failed_time = t0 + (double)(k + 1) * h;
        c->d.time = t0 + (double)k * h;
        c->d.y_valid = 0;
        return fail(c, "fmi2DoStep: state '%s' became %g at t = %.17g s (substep %ld of %ld of the step "
                       "from t = %.17g s); the FMU refuses further steps",
                    kc_state_names[i], c->x_next[i], c->d.failed_time, k + 1, n, t0);
    }
    memcpy(c->d.x, c->x_next, NX * sizeof(double));
    c->explicit_substeps++;
    return fmi2OK;
}

#if KC_MULTISTEP_SUBSTEPS > 0
/* KC_MULTISTEP_SUBSTEPS substeps of h in one kc_multistep call. Returns 1 when its result was taken; 0 when
 * the model flagged it as explicit (a limit may act within the group), it failed, or a state is not finite:
 * x is then untouched and the caller runs the substeps with kc_step, which is the model's definition (and
 * reports a failure with its substep and time). */
static int composed_substeps(Instance *c, double h) {
    double explicit_flag = 1.0;
    c->arg[0] = c->d.x;
    c->arg[1] = c->d.u;
    c->arg[2] = c->d.p;
    c->arg[3] = &h;
    c->res[0] = c->x_next;
    c->res[1] = &explicit_flag;
    if (kc_multistep(c->arg, c->res, c->iw, c->w, c->mem_multistep)) return 0;
    if (explicit_flag != 0.0 || first_nonfinite(c->x_next, NX) >= 0) return 0;
    memcpy(c->d.x, c->x_next, NX * sizeof(double));
    c->composed_calls++;
    return 1;
}
#endif

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *c = (Instance *)comp;
    const double t0 = currentCommunicationPoint, H = communicationStepSize;
    double n_real, h;
    long n, k;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) return fmi2Error;
    if (c->d.mode == MODE_ERROR) {
        if (c->d.failed_state >= 0)
            return fail(c, "fmi2DoStep refused: state '%s' became non-finite at t = %.17g s; restore a state "
                           "with fmi2SetFMUstate or call fmi2Reset",
                        kc_state_names[c->d.failed_state], c->d.failed_time);
        if (c->refused[0] != '\0')
            return fail(c, "fmi2DoStep refused: an input was refused with fmi2Error at t = %.17g s (%s); call "
                           "fmi2Reset or restore a state with fmi2SetFMUstate",
                        c->d.failed_time, c->refused);
        return fail(c, "fmi2DoStep refused: the instance is in error mode");
    }
    if (c->d.mode != MODE_STEP)
        return fail(c, "fmi2DoStep: not allowed in mode %s (initialize first)", mode_names[c->d.mode]);
    if (!(H > 0.0) || !isfinite(H))
        return fail(c, "fmi2DoStep: communication step size %g must be positive and finite", H);
    if (!isfinite(t0)) return fail(c, "fmi2DoStep: communication point %g is not finite", t0);
    /* The -1e-9 keeps a step that is a whole multiple of the internal step up to rounding from
     * getting one extra substep. */
    n_real = ceil(H / KC_INTERNAL_STEP - 1e-9);
    if (n_real < 1.0) n_real = 1.0;
    if (n_real > 1e9)
        return fail(c, "fmi2DoStep: step size %g s would need %.0f substeps of %g s (limit 1e9)", H, n_real,
                    KC_INTERNAL_STEP);
    n = (long)n_real;
    h = H / n_real;
    /* The model is time-invariant: the master's clock is adopted, so the two cannot drift apart. */
    c->d.time = t0;
    for (k = 0; k < n; k++) {
#if KC_MULTISTEP_SUBSTEPS > 0
        /* Each whole group of KC_MULTISTEP_SUBSTEPS substeps (counted from the step's start) in one call
         * where the model vouches for it; a group it does not, and the remainder, substep by substep. */
        if (k % KC_MULTISTEP_SUBSTEPS == 0 && n - k >= KC_MULTISTEP_SUBSTEPS && composed_substeps(c, h)) {
            k += KC_MULTISTEP_SUBSTEPS - 1;
            continue;
        }
#endif
        if (explicit_substep(c, t0, h, k, n) != fmi2OK) return fmi2Error;
    }
    c->d.time = t0 + H;
    c->d.y_valid = 0;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------------ */
/* kneecosim extensions: one communication step in one call, and the substep counts (left out when     */
/* KNEECOSIM_NO_FUSED_STEP is defined: the FMU then exports the standard FMI 2.0 functions only)      */
#ifndef KNEECOSIM_NO_FUSED_STEP

/* kneecosim_step: fmi2SetReal(vr_in, n_in, u), then fmi2DoStep(t, h, noSetFMUStatePriorToCurrentPoint =
 * fmi2True), then fmi2GetReal(vr_out, n_out, y) - the very same functions, so the same checks, results,
 * logger messages and statuses as the three calls made one after another. It stops at the first call that
 * does not return fmi2OK and returns that call's status; *failed_call (if not NULL) is then 1, 2 or 3 for
 * SetReal, DoStep or GetReal (0 when all three returned fmi2OK), so the caller can tell which one failed
 * and, for a warning it accepts, make the remaining calls itself. n_in = 0 steps without setting inputs.
 *
 * Not part of FMI 2.0 (an FMU may export extra functions): an importer that does not know it uses the
 * standard functions. It exists because through a foreign-function interface such as Python's ctypes each
 * call costs about as much as the model's work in a 1 ms step. */
FMI2_Export fmi2Status kneecosim_step(fmi2Component comp, const fmi2ValueReference vr_in[], size_t n_in,
                                      const fmi2Real u[], fmi2Real t, fmi2Real h,
                                      const fmi2ValueReference vr_out[], size_t n_out, fmi2Real y[],
                                      int *failed_call) {
    fmi2Status status;
    if (failed_call != NULL) *failed_call = 1;
    status = fmi2SetReal(comp, vr_in, n_in, u);
    if (status != fmi2OK) return status;
    if (failed_call != NULL) *failed_call = 2;
    status = fmi2DoStep(comp, t, h, fmi2True);
    if (status != fmi2OK) return status;
    if (failed_call != NULL) *failed_call = 3;
    status = fmi2GetReal(comp, vr_out, n_out, y);
    if (status != fmi2OK) return status;
    if (failed_call != NULL) *failed_call = 0;
    return fmi2OK;
}

/* kneecosim_substep_counts: how this instance's doSteps ran their substeps since instantiation (fmi2Reset
 * and FMU states leave the counts alone): *composed_calls kc_multistep calls whose result was used (each
 * KC_MULTISTEP_SUBSTEPS substeps; always 0 for a model without kc_multistep), *explicit_substeps substeps
 * run one by one with kc_step. Diagnostics for tests and benchmarks; either pointer may be NULL. */
FMI2_Export fmi2Status kneecosim_substep_counts(fmi2Component comp, long long *composed_calls,
                                                long long *explicit_substeps) {
    Instance *c = (Instance *)comp;
    if (c == NULL) return fmi2Error;
    if (composed_calls != NULL) *composed_calls = c->composed_calls;
    if (explicit_substeps != NULL) *explicit_substeps = c->explicit_substeps;
    return fmi2OK;
}
#endif /* KNEECOSIM_NO_FUSED_STEP */

fmi2Status fmi2CancelStep(fmi2Component comp) {
    return fail((Instance *)comp, "fmi2CancelStep: %s steps synchronously; there is nothing to cancel",
                KC_MODEL_NAME);
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    (void)value;
    return fail((Instance *)comp, "fmi2GetStatus: status kind %d is not available (%s steps synchronously)",
                (int)s, KC_MODEL_NAME);
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    Instance *c = (Instance *)comp;
    if (c == NULL) return fmi2Error;
    if (s == fmi2LastSuccessfulTime && value != NULL) {
        *value = c->d.time;
        return fmi2OK;
    }
    return fail(c, "fmi2GetRealStatus: status kind %d is not available (only fmi2LastSuccessfulTime)", (int)s);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    (void)value;
    return fail((Instance *)comp, "fmi2GetIntegerStatus: status kind %d is not available", (int)s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *c = (Instance *)comp;
    if (c == NULL) return fmi2Error;
    if (s == fmi2Terminated && value != NULL) {
        *value = fmi2False; /* the model never asks to end the simulation */
        return fmi2OK;
    }
    return fail(c, "fmi2GetBooleanStatus: status kind %d is not available (only fmi2Terminated)", (int)s);
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    (void)value;
    return fail((Instance *)comp, "fmi2GetStringStatus: status kind %d is not available", (int)s);
}

/* The co-simulation master's inner loop in C: the FMU-to-FMU exchange of kneecosim.cosim.master.Execution,
 * for spans of base steps in which no Python code has to run (see cosim/native_loop.py, which builds the
 * plan and drives this loop, and docs/architecture.md, "The master's stepping").
 *
 * Per base step j (t = t0 + j h), for each component of the plan in the master's order that steps in it
 * (j % multiple == 0): gather its connected inputs from the value vector v, set them, fmi2DoStep(t,
 * multiple h), get its outputs into v (Gauss-Seidel: one component after another; Jacobi: all gather
 * first, all step, then all write). Then, after the step, the recorders that are due append a row and the
 * threshold stop conditions are tested. It is the same arithmetic, on the same doubles, in the same order
 * as the Python loop, so the results are bit-identical: the only floating-point operation here is
 * t0 + j h, compiled with -ffp-contract=off so that it is not fused into an FMA that Python would not do.
 *
 * The loop returns to Python (KC_*, in L->reason) before a base step in which a component it cannot drive
 * steps (a Python component, a hardware adapter), after a base step after which Python code is due (an
 * observer other than a recorder, a stop condition's Python check), when a threshold stop fired, when a
 * recorder due after the next step is full, at the end of the span, or at the first FMI call that does
 * not return fmi2OK (a warning the component accepts excepted, as FMUComponent accepts it).
 *
 * The FMI functions are called through pointers taken from the library fmpy loaded, on the component's
 * own buffers, so the FMU sees the very calls FMUComponent makes: kneecosim_step when the FMU exports it,
 * else fmi2SetReal / fmi2DoStep / fmi2GetReal. */

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define KC_EXPORT __attribute__((visibility("default")))

typedef int (*SetRealFn)(void *, const unsigned int *, size_t, const double *);
typedef int (*GetRealFn)(void *, const unsigned int *, size_t, double *);
typedef int (*DoStepFn)(void *, double, double, int);
typedef int (*FusedFn)(void *, const unsigned int *, size_t, const double *, double, double,
                       const unsigned int *, size_t, double *, int *);

enum { KIND_FMU = 0, KIND_SAMPLES = 1 };

/* Keep in the same order as the ctypes structures of cosim/native_loop.py (checked there by size). */
typedef struct {
    int64_t native;          /* 1: driven here; 0: the loop returns before a base step in which it steps */
    int64_t kind;            /* KIND_FMU, or KIND_SAMPLES: a table of outputs (cosim.python_component.SampledSource) */
    int64_t multiple;        /* steps every that many base steps */
    double step;             /* multiple * h [s], as the master computed it */
    void *instance;          /* fmi2Component */
    SetRealFn set_real;
    DoStepFn do_step;
    GetRealFn get_real;
    FusedFn fused;           /* kneecosim_step, or NULL */
    const unsigned int *vr_in;
    int64_t n_in;
    double *u;               /* the component's input buffer (FMUComponent.input_buffer) */
    const unsigned int *vr_out;
    int64_t n_out;
    double *y;               /* the component's output buffer */
    const int64_t *in_index; /* n_in indices into v */
    int64_t gather;          /* some input is connected: gather and set the inputs before every step */
    int64_t out_offset;      /* the outputs are v[out_offset : out_offset + n_out] */
    int64_t allow_warnings;  /* fmi2Warning is accepted, as FMUComponent(allow_warnings=True) does */
    int *failed_call;        /* kneecosim_step's report (the component's own int) */
    const double *samples;   /* KIND_SAMPLES: n_samples rows of n_out outputs, row-major */
    int64_t n_samples;
    int64_t *count;          /* KIND_SAMPLES: the component's own step counter */
} Slot;

typedef struct {
    const int64_t *index; /* n_signals indices into v */
    int64_t n_signals;
    int64_t every;        /* a row after every base step whose count is a multiple of this */
    double *time;         /* capacity sample times [s] */
    double *data;         /* capacity x n_signals, row-major */
    int64_t capacity;
    int64_t rows;         /* in/out */
} Record;

typedef struct {
    int64_t index; /* into v */
    double level;  /* stop once v[index] > level */
} Threshold;

typedef struct {
    int64_t period;  /* Python is due after base step j when (j + 1) % period == residue */
    int64_t residue;
} Due;

typedef struct {
    double *v;
    double t0, h;
    int64_t jacobi;
    int64_t n_slots;
    Slot *slots;
    int64_t n_records;
    Record *records;
    int64_t n_thresholds;
    Threshold *thresholds;
    int64_t n_due;
    Due *due;
    int64_t record_pending; /* record the rows of a base step after which Python is due before returning
                               (there are no Python observers: what is due is a stop condition) */
    /* in */
    int64_t j_end;          /* the span ends before base step j_end */
    int64_t first;          /* the first base step starts at this slot (the Python loop did the ones before) */
    /* in/out */
    int64_t step;           /* base steps done (j of the next base step) */
    int64_t reason;         /* out: KC_* */
    int64_t failed_slot;    /* out, KC_ERROR: which slot */
    int64_t failed_call;    /* out, KC_ERROR: 1 SetReal, 2 DoStep, 3 GetReal */
    int64_t failed_status;  /* out, KC_ERROR: the fmi2Status */
} Loop;

enum {
    KC_END = 0,         /* step == the end of the span */
    KC_PYTHON_STEP = 1, /* base step `step` has a component this loop cannot drive: not started */
    KC_PENDING = 2,     /* base step step-1 was stepped; its observers (unless record_pending: its rows are
                           recorded) and stop condition are Python's */
    KC_STOP = 3,        /* a threshold stop condition fired after base step step-1 (rows recorded) */
    KC_FULL = 4,        /* a recorder due after base step `step` is full: nothing of it done (from `first`) */
    KC_ERROR = 5        /* an FMI call failed in base step `step` (not finished) */
};

/* One component's step: an FMU's set / doStep / get as FMUComponent.step_io makes them, or a table's next
 * row as SampledSource.step takes it. Returns 0, or the failed FMI call (1-3). */
static int step_one(Slot *s, double t, int set_inputs, int *status) {
    int st;
    int from = 1;
    if (s->kind == KIND_SAMPLES) {
        int64_t k = *s->count;
        if (k > s->n_samples - 1) k = s->n_samples - 1;
        memcpy(s->y, s->samples + k * s->n_out, (size_t)s->n_out * sizeof(double));
        *s->count += 1;
        return 0;
    }
    if (s->fused != NULL) {
        st = s->fused(s->instance, s->vr_in, set_inputs ? (size_t)s->n_in : 0, s->u, t, s->step, s->vr_out,
                      (size_t)s->n_out, s->y, s->failed_call);
        if (st == 0) return 0;
        from = *s->failed_call;
        if (!(st == 1 && s->allow_warnings)) {
            *status = st;
            return from;
        }
        if (from == 3) return 0; /* the warning came from GetReal: the outputs are there */
        from += 1;                /* an accepted warning: the remaining calls one by one, as Python does */
    } else if (!set_inputs) {
        from = 2;
    }
    if (from <= 1) {
        st = s->set_real(s->instance, s->vr_in, (size_t)s->n_in, s->u);
        if (st != 0 && !(st == 1 && s->allow_warnings)) {
            *status = st;
            return 1;
        }
    }
    if (from <= 2) {
        st = s->do_step(s->instance, t, s->step, 1);
        if (st != 0 && !(st == 1 && s->allow_warnings)) {
            *status = st;
            return 2;
        }
    }
    st = s->get_real(s->instance, s->vr_out, (size_t)s->n_out, s->y);
    if (st != 0 && !(st == 1 && s->allow_warnings)) {
        *status = st;
        return 3;
    }
    return 0;
}

static void gather(const double *v, Slot *s) {
    for (int64_t i = 0; i < s->n_in; ++i) s->u[i] = v[s->in_index[i]];
}

static int fail(Loop *L, int64_t k, int call, int status) {
    L->reason = KC_ERROR;
    L->failed_slot = k;
    L->failed_call = call;
    L->failed_status = status;
    return KC_ERROR;
}

static void record(Loop *L, int64_t count) {
    const double t_after = L->t0 + (double)count * L->h;
    for (int64_t r = 0; r < L->n_records; ++r) {
        Record *rec = &L->records[r];
        if (count % rec->every) continue;
        double *row = rec->data + rec->rows * rec->n_signals;
        rec->time[rec->rows] = t_after;
        for (int64_t i = 0; i < rec->n_signals; ++i) row[i] = L->v[rec->index[i]];
        rec->rows += 1;
    }
}

/* Run base steps from L->step until L->j_end (exclusive) or an earlier return (see KC_*). The first base
 * step starts at slot L->first (the Python loop has stepped the slots before it: Gauss-Seidel only). */
KC_EXPORT int kneecosim_loop_run(Loop *L) {
    double *v = L->v;
    const double t0 = L->t0, h = L->h;
    const int64_t j_end = L->j_end;
    int64_t first = L->first;
    int64_t j = L->step;
    while (j < j_end) {
        const double t = t0 + (double)j * h;
        const int64_t count = j + 1;
        for (int64_t k = first; k < L->n_slots; ++k) {
            const Slot *s = &L->slots[k];
            if (!s->native && j % s->multiple == 0) {
                L->step = j;
                L->reason = KC_PYTHON_STEP;
                return KC_PYTHON_STEP;
            }
        }
        for (int64_t r = 0; r < L->n_records; ++r) {
            const Record *rec = &L->records[r];
            if (count % rec->every == 0 && rec->rows >= rec->capacity) {
                L->step = j;
                L->reason = KC_FULL;
                return KC_FULL;
            }
        }
        if (L->jacobi) {
            for (int64_t k = 0; k < L->n_slots; ++k) {
                Slot *s = &L->slots[k];
                if (j % s->multiple == 0 && s->gather) gather(v, s);
            }
            for (int64_t k = 0; k < L->n_slots; ++k) {
                Slot *s = &L->slots[k];
                int status = 0, call;
                if (j % s->multiple) continue;
                call = step_one(s, t, (int)s->gather, &status);
                if (call) {
                    L->step = j;
                    return fail(L, k, call, status);
                }
            }
            for (int64_t k = 0; k < L->n_slots; ++k) {
                Slot *s = &L->slots[k];
                if (j % s->multiple == 0) memcpy(v + s->out_offset, s->y, (size_t)s->n_out * sizeof(double));
            }
        } else {
            for (int64_t k = first; k < L->n_slots; ++k) {
                Slot *s = &L->slots[k];
                int status = 0, call;
                if (j % s->multiple) continue;
                if (s->gather) gather(v, s);
                call = step_one(s, t, (int)s->gather, &status);
                if (call) {
                    L->step = j;
                    return fail(L, k, call, status);
                }
                memcpy(v + s->out_offset, s->y, (size_t)s->n_out * sizeof(double));
            }
        }
        first = 0;
        j = count;
        L->step = j;
        for (int64_t d = 0; d < L->n_due; ++d) {
            if (count % L->due[d].period == L->due[d].residue) {
                if (L->record_pending) record(L, count);
                L->reason = KC_PENDING;
                return KC_PENDING;
            }
        }
        record(L, count);
        for (int64_t k = 0; k < L->n_thresholds; ++k) {
            if (v[L->thresholds[k].index] > L->thresholds[k].level) {
                L->reason = KC_STOP;
                return KC_STOP;
            }
        }
    }
    L->reason = KC_END;
    return KC_END;
}

/* sizeof of the structures, so that Python can check its ctypes layout against the compiler's. */
KC_EXPORT int64_t kneecosim_loop_sizes(int64_t which) {
    switch (which) {
        case 0: return (int64_t)sizeof(Slot);
        case 1: return (int64_t)sizeof(Record);
        case 2: return (int64_t)sizeof(Threshold);
        case 3: return (int64_t)sizeof(Due);
        case 4: return (int64_t)sizeof(Loop);
        default: return -1;
    }
}

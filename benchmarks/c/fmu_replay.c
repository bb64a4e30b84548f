/* The C floor of a co-simulation: FMU steps replayed from a tape in a plain C loop (for
 * benchmarks/master_overhead.py). Each call copies its taped inputs into the FMU's input buffer and
 * makes the one kneecosim_step call the master makes, with nothing else around it: what remains of a base
 * step when the master costs nothing. */

#include <stddef.h>
#include <stdint.h>
#include <string.h>

typedef int (*FusedFn)(void *, const unsigned int *, size_t, const double *, double, double,
                       const unsigned int *, size_t, double *, int *);

typedef struct {
    void *instance;
    FusedFn fused;
    const unsigned int *vr_in;
    int64_t n_in;
    double *u;
    const unsigned int *vr_out;
    int64_t n_out;
    double *y;
    int *failed_call;
} Fmu;

/* Call k: FMU which[k] steps from t[k] by h[k] with inputs u[k * stride ...]. Returns 0, or k + 1 of the
 * first call that did not return fmi2OK. */
__attribute__((visibility("default"))) int64_t kc_replay(const Fmu *fmus, int64_t n_calls, const int64_t *which,
                                                         const double *t, const double *h, const double *u,
                                                         int64_t stride) {
    for (int64_t k = 0; k < n_calls; ++k) {
        const Fmu *f = &fmus[which[k]];
        memcpy(f->u, u + k * stride, (size_t)f->n_in * sizeof(double));
        if (f->fused(f->instance, f->vr_in, (size_t)f->n_in, f->u, t[k], h[k], f->vr_out, (size_t)f->n_out, f->y,
                     f->failed_call) != 0)
            return k + 1;
    }
    return 0;
}

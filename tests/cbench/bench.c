#define _POSIX_C_SOURCE 199309L
/* Times the generated C functions in a plain C loop (no Python, no CasADi
 * runtime): make bench compiles this together with the generated C units.
 * Usage: bench NAME N_EVAL < inputs  (inputs: n_sets, then n_sets blocks of
 * every input's doubles, concatenated).  Prints ns per evaluation. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "cablesus_generated.h"

typedef int (*eval_t)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);
typedef int (*work_t)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);
typedef casadi_int (*count_t)(void);
typedef const casadi_int *(*sp_t)(casadi_int);

struct entry { const char *name; eval_t f; work_t work; count_t n_in, n_out; sp_t sp_in, sp_out; };
#define ENTRY(n) { #n, n, n##_work, n##_n_in, n##_n_out, n##_sparsity_in, n##_sparsity_out }
static const struct entry table[] = {
    ENTRY(full_dynamics), ENTRY(cable_tension), ENTRY(energy), ENTRY(ball_plate_blocks),
    ENTRY(controller), ENTRY(closed_loop), ENTRY(closed_loop_no_feedforward),
    ENTRY(controller_health), ENTRY(attitude_errors), ENTRY(closed_loop_signals),
    ENTRY(slack_dynamics), ENTRY(closed_loop_slack), ENTRY(closed_loop_mpc), ENTRY(closed_loop_slack_mpc),
};

static casadi_int nnz(const casadi_int *sp) {
    casadi_int ncol = sp[1];
    return sp[2] ? ncol * sp[0] : sp[2 + ncol];
}

int main(int argc, char **argv) {
    if (argc != 3) { fprintf(stderr, "usage: bench NAME N_EVAL < inputs\n"); return 2; }
    const struct entry *e = NULL;
    for (size_t j = 0; j < sizeof table / sizeof *table; ++j)
        if (!strcmp(table[j].name, argv[1])) e = &table[j];
    if (!e) { fprintf(stderr, "bench: unknown function %s\n", argv[1]); return 2; }
    long n_eval = atol(argv[2]);
    long n_sets;
    if (scanf("%ld", &n_sets) != 1 || n_sets <= 0) { fprintf(stderr, "bench: bad input\n"); return 2; }
    casadi_int n_in = e->n_in(), n_out = e->n_out(), per_set = 0, out_size = 0;
    for (casadi_int k = 0; k < n_in; ++k) per_set += nnz(e->sp_in(k));
    for (casadi_int k = 0; k < n_out; ++k) out_size += nnz(e->sp_out(k));
    double *in = malloc(sizeof(double) * per_set * n_sets), *out = malloc(sizeof(double) * out_size);
    for (long k = 0; k < per_set * n_sets; ++k)
        if (scanf("%lf", &in[k]) != 1) { fprintf(stderr, "bench: short input\n"); return 2; }
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    e->work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const casadi_real **arg = malloc(sizeof(*arg) * (sz_arg > n_in ? sz_arg : n_in));
    casadi_real **res = malloc(sizeof(*res) * (sz_res > n_out ? sz_res : n_out));
    casadi_int *iw = malloc(sizeof(casadi_int) * (sz_iw + 1));
    casadi_real *w = malloc(sizeof(casadi_real) * (sz_w + 1));
    double sink = 0;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long it = 0; it < n_eval; ++it) {
        const double *set = in + (it % n_sets) * per_set;
        casadi_int off = 0;
        for (casadi_int k = 0; k < n_in; ++k) { arg[k] = set + off; off += nnz(e->sp_in(k)); }
        off = 0;
        for (casadi_int k = 0; k < n_out; ++k) { res[k] = out + off; off += nnz(e->sp_out(k)); }
        if (e->f(arg, res, iw, w, 0)) { fprintf(stderr, "bench: evaluation failed\n"); return 1; }
        sink += out[it % out_size];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double ns = ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / n_eval;
    printf("%.2f %g\n", ns, sink);
    return 0;
}

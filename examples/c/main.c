/* Evaluate the generated closed_loop in plain C, without Python or cablesus.
 *
 *   closed_loop_demo STATE_FILE
 *
 * STATE_FILE holds the numbers of x, p and k (docs/interface.md; their sizes are read from the
 * function's own sparsity, so nothing here changes when a layout grows), separated by white space;
 * xdot is printed one number per line. */
#include <stdio.h>
#include <stdlib.h>
#include "cablesus_generated.h"

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s STATE_FILE\n", argv[0]);
        return 2;
    }
    FILE *fh = fopen(argv[1], "r");
    if (!fh) {
        fprintf(stderr, "%s: cannot open %s\n", argv[0], argv[1]);
        return 2;
    }
    /* a sparsity pattern is (nrow, ncol, ...): the sizes of x, p, k and xdot */
    casadi_int nx = closed_loop_sparsity_in(0)[0], np_ = closed_loop_sparsity_in(1)[0];
    casadi_int nk = closed_loop_sparsity_in(2)[0], nxdot = closed_loop_sparsity_out(0)[0];
    casadi_real *x = malloc(sizeof(*x) * (size_t)nx), *p = malloc(sizeof(*p) * (size_t)np_);
    casadi_real *k = malloc(sizeof(*k) * (size_t)nk), *xdot = malloc(sizeof(*xdot) * (size_t)nxdot);
    casadi_real *blocks[3] = {x, p, k};
    const casadi_int sizes[3] = {nx, np_, nk};
    for (int b = 0; b < 3; ++b)
        for (casadi_int j = 0; j < sizes[b]; ++j)
            if (fscanf(fh, "%lf", &blocks[b][j]) != 1) {
                fprintf(stderr, "%s: %s: expected %lld numbers\n", argv[0], argv[1], (long long)(nx + np_ + nk));
                return 2;
            }
    fclose(fh);

    /* CasADi's C API: ask for the work sizes, then call with argument and result pointers. */
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    if (closed_loop_work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
    const casadi_real **arg = malloc(sizeof(*arg) * (size_t)sz_arg);
    casadi_real **res = malloc(sizeof(*res) * (size_t)sz_res);
    casadi_int *iw = malloc(sizeof(*iw) * (size_t)(sz_iw + 1));
    casadi_real *w = malloc(sizeof(*w) * (size_t)(sz_w + 1));
    arg[0] = x; arg[1] = p; arg[2] = k;
    res[0] = xdot;
    closed_loop_incref();
    int mem = closed_loop_checkout();
    int flag = closed_loop(arg, res, iw, w, mem);
    closed_loop_release(mem);
    closed_loop_decref();
    if (flag) {
        fprintf(stderr, "%s: closed_loop failed\n", argv[0]);
        return 1;
    }
    for (casadi_int j = 0; j < nxdot; ++j) printf("%.17g\n", xdot[j]);
    free(arg); free(res); free(iw); free(w);
    free(x); free(p); free(k); free(xdot);
    return 0;
}

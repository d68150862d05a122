/* Generated from cablesus/driver_contract.py (SEGMENT_KINDS, STATUSES, SPEC) -- do not edit.
 * Change the declaration there, then run: python -m cablesus.driver_contract */
#ifndef CABLESUS_LIE_RK_SPEC_H
#define CABLESUS_LIE_RK_SPEC_H

/* segment kinds: how a segment of the state moves (cablesus.layout's kinds) */
enum {
  SEG_VECTOR = 0,
  SEG_ROTATION = 1,
  SEG_DIRECTION = 2,
};

/* the statuses of a session (lrk_status, lrk_advance) */
enum {
  LRK_RUNNING = 0, /* the attempt budget is used: call again */
  LRK_DONE = 1, /* t_final reached */
  LRK_NONFINITE = 2, /* a non-finite state */
  LRK_SINGULAR = 3, /* min |mu_i| below min_mu at a new state */
  LRK_COLLAPSE = 4, /* a step below h_min */
  LRK_STALLED = 5, /* a stall window advanced t by less than stall_min_dt */
  LRK_BOUND = 6, /* |x_i| beyond bound_i at a new state */
  LRK_FAILED = 7, /* the generated function failed to evaluate */
  LRK_EVENT = 8, /* a guard turned negative */
};

/* what Python fills in (cablesus/driver_contract.py builds its ctypes mirror from the same
   declaration) */
typedef struct {
  /* the generated function: its CasADi C API */
  void *eval; /* int (*)(const double **arg, double **res, cs_int *iw, double *w, int mem) */
  void *work; /* int (*)(cs_int *sz_arg, cs_int *sz_res, cs_int *sz_iw, cs_int *sz_w) */
  void *checkout; /* int (*)(void); NULL: memory slot 0 */
  void *release; /* void (*)(int); NULL: nothing to release */
  int n_in; /* inputs */
  int n_out; /* outputs */
  int x_arg; /* the state's input */
  int xdot_out; /* the xdot output */
  int minmu_out; /* the min |mu| output; < 0: none */
  const double **fixed_args; /* n_in pointers; the x slot is ignored */
  /* the layout */
  int nx; /* state entries */
  int nt; /* local coordinates */
  int nseg; /* segments */
  const int *seg_kind; /* nseg: each segment's SEG_* kind */
  const int *seg_x; /* nseg: its offset in x */
  const int *seg_t; /* nseg: its offset in the local coordinates */
  const int *seg_n; /* nseg: its size in x */
  const int *seg_rate; /* nseg: its rate's offset in x; < 0: none (a vector) */
  /* the method */
  int stages; /* s; K has s+1 rows (the last is the FSAL stage) */
  const double *A; /* s x s, row major */
  const double *B; /* s */
  const double *C; /* s */
  int adaptive; /* 1: error control with E3/E5 (DOP853 form); 0: fixed h */
  const double *E3; /* s+1 */
  const double *E5; /* s+1 */
  int n_extra; /* dense output: extra stages (3 for DOP853) */
  const double *A_extra; /* n_extra x (s+1+n_extra) */
  const double *D; /* n_dense x (s+1+n_extra) */
  int n_dense; /* rows of D (4 for DOP853) */
  double err_exponent; /* 1/(order of the error estimator + 1) */
  /* settings */
  double rtol; /* relative tolerance */
  double atol; /* absolute tolerance */
  double h_init; /* first step; <= 0: Hairer's choice (the fixed method's h) */
  double h_max; /* largest step */
  double h_min; /* a smaller step is a collapse */
  double t_final; /* the run's end */
  double safety; /* step-size controller: safety factor */
  double fac_min; /* smallest h_new/h */
  double fac_max; /* largest h_new/h */
  double beta; /* Lund's PI exponent */
  double min_mu; /* stop when min |mu_i| < this */
  const double *bound; /* nx: stop when |x_i| > bound_i (inf: none) */
  long stall_window; /* attempts per stall window; 0: no stall stop */
  double stall_min_dt; /* t must advance by this per window */
  long stall_attempts0; /* attempts already in the window at the start (carried over a restart) */
  double stall_t0; /* where that window began (a fresh run: its t0) */
  /* events (hybrid models): a guard output that turns negative ends the run at its root */
  int guard_out; /* < 0: none */
  int n_guard; /* guard entries */
  double event_tol; /* the root is located to this, in t */
} lrk_spec;

#endif

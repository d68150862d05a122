/*
 * cablesus -- the one integration driver: explicit Runge--Kutta--Munthe-Kaas
 * (RKMK) on R^n x SO(3)^a x (S^2)^b, over any generated closed-loop function.
 *
 * This file knows no model.  Python (cablesus/integrate.py) hands it
 *   - a CasADi-generated function (its C API: eval, work sizes, checkout),
 *     with the index of its state input and of its xdot / min|mu| outputs;
 *   - the layout as segments, each a vector, a rotation (R <- R exp(hat th),
 *     body rate) or a direction (q <- exp(hat ph) q, spatial rate), read off
 *     the kinds of cablesus.layout;
 *   - a Butcher tableau (SciPy's DOP853 coefficients, or classical RK4), and,
 *     for the adaptive method, its embedded error weights and dense output.
 *
 * RKMK integrates, inside each step, the local ODE of the increment
 *   theta' = dexp^{-1}_theta(f(x (+) theta)),   theta(0) = 0,
 * in the Lie algebra, where dexp^{-1} of so(3) is used in closed form.  So
 * the order, the embedded error estimate and the continuous extension of the
 * tableau all carry over unchanged, and every stage point lies exactly on the
 * manifold (Rodrigues' formula).
 *
 * The step-size controller is Hairer's (DOP853 with Lund stabilisation,
 * i.e. a PI controller), accept/reject per step, on SciPy's DOP853 error
 * norm over the local coordinates.  Stops: non-finite state, singular
 * command (min |mu_i| from the FSAL evaluation), step collapse, divergence
 * bounds, and a stall budget (a window of attempts that advances t too little;
 * a run restarted at an event carries its window on).
 *
 * The contract with Python (segment kinds, statuses, lrk_spec) is generated
 * from cablesus/driver_contract.py into lie_rk_spec.h.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "lie_rk_spec.h" /* the contract with Python: segment kinds, statuses, lrk_spec (generated) */

typedef long long int cs_int;
typedef int (*cs_eval_t)(const double **arg, double **res, cs_int *iw, double *w, int mem);
typedef int (*cs_work_t)(cs_int *sz_arg, cs_int *sz_res, cs_int *sz_iw, cs_int *sz_w);
typedef int (*cs_checkout_t)(void);
typedef void (*cs_release_t)(int);

typedef struct {
  const lrk_spec *sp;
  int mem;
  const double **arg;
  double **res;
  cs_int *iw;
  double *w;
  double *x, *xn, *y, *xdot, *th, *fv, *K, *F, *scale, *g_eval, *g_new;
  double t, h, err_old, stop_value, stop_t;
  double h_free; /* the step proposed after the last accepted step that t_end did not cut (at first: h) */
  int rejected_last, last_nonfinite, status, stop_index;
  long n_eval, n_accept, n_reject, window_attempts;
  double window_t;
} lrk_t;

static void hat_mul(const double *a, const double *b, double *out) { /* out = a x b */
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

/* Rodrigues: E = exp(hat(v)), row major. */
static void expm_so3(const double *v, double *E) {
  double t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2], a, b;
  if (t2 < 1e-8) {
    a = 1 - t2 / 6 + t2 * t2 / 120;
    b = 0.5 - t2 / 24 + t2 * t2 / 720;
  } else {
    double t = sqrt(t2);
    a = sin(t) / t;
    b = (1 - cos(t)) / t2;
  }
  double S[9] = {0, -v[2], v[1], v[2], 0, -v[0], -v[1], v[0], 0};
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) {
      double s2 = 0;
      for (int k = 0; k < 3; k++) s2 += S[3 * i + k] * S[3 * k + j];
      E[3 * i + j] = (i == j) + a * S[3 * i + j] + b * s2;
    }
}

/* dexp^{-1}_v(u) = u - (v x u)/2 + c(|v|) v x (v x u), c = (1 - (t/2) cot(t/2)) / t^2 (sign = -1 flips v). */
static void dexpinv(const double *v_in, double sign, const double *u, double *out) {
  double v[3] = {sign * v_in[0], sign * v_in[1], sign * v_in[2]};
  double t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2], c;
  if (t2 < 1e-4)
    c = 1.0 / 12 + t2 / 720 + t2 * t2 / 30240 + t2 * t2 * t2 / 1209600;
  else {
    double t = sqrt(t2);
    c = (1 - 0.5 * t / tan(0.5 * t)) / t2;
  }
  double vu[3], vvu[3];
  hat_mul(v, u, vu);
  hat_mul(v, vu, vvu);
  for (int i = 0; i < 3; i++) out[i] = u[i] - 0.5 * vu[i] + c * vvu[i];
}

/* y = x (+) th: the point reached from x by the local coordinates th. */
static void retract(const lrk_spec *sp, const double *x, const double *th, double *y) {
  for (int s = 0; s < sp->nseg; s++) {
    const double *xs = x + sp->seg_x[s], *ts = th + sp->seg_t[s];
    double *ys = y + sp->seg_x[s], E[9];
    switch (sp->seg_kind[s]) {
      case SEG_VECTOR:
        for (int j = 0; j < sp->seg_n[s]; j++) ys[j] = xs[j] + ts[j];
        break;
      case SEG_ROTATION: /* R exp(hat th) */
        expm_so3(ts, E);
        for (int i = 0; i < 3; i++)
          for (int j = 0; j < 3; j++)
            ys[3 * i + j] = xs[3 * i] * E[j] + xs[3 * i + 1] * E[3 + j] + xs[3 * i + 2] * E[6 + j];
        break;
      default: /* SEG_DIRECTION: exp(hat ph) q */
        expm_so3(ts, E);
        for (int i = 0; i < 3; i++) ys[i] = E[3 * i] * xs[0] + E[3 * i + 1] * xs[1] + E[3 * i + 2] * xs[2];
    }
  }
}

/* The model at y: xdot (and min |mu|) into the session's buffers; 0 on success. */
static int evaluate(lrk_t *S, const double *y, double *min_mu) {
  const lrk_spec *sp = S->sp;
  for (int j = 0; j < sp->n_in; j++) S->arg[j] = sp->fixed_args[j];
  S->arg[sp->x_arg] = y;
  for (int j = 0; j < sp->n_out; j++) S->res[j] = NULL;
  S->res[sp->xdot_out] = S->xdot;
  double mm = INFINITY;
  if (sp->minmu_out >= 0) S->res[sp->minmu_out] = &mm;
  if (sp->guard_out >= 0) S->res[sp->guard_out] = S->g_eval;
  S->n_eval++;
  if (((cs_eval_t)sp->eval)(S->arg, S->res, S->iw, S->w, S->mem)) return 1;
  *min_mu = mm;
  return 0;
}

/* out = d theta/dt at theta: dexp^{-1}_theta of the rates at y = x (+) theta. */
static int rate(lrk_t *S, const double *y, const double *th, double *out, double *min_mu) {
  const lrk_spec *sp = S->sp;
  if (evaluate(S, y, min_mu)) return 1;
  for (int s = 0; s < sp->nseg; s++) {
    double *o = out + sp->seg_t[s];
    const double *r = y + sp->seg_rate[s];
    switch (sp->seg_kind[s]) {
      case SEG_VECTOR:
        memcpy(o, S->xdot + sp->seg_x[s], sizeof(double) * sp->seg_n[s]);
        break;
      case SEG_ROTATION: /* body rate W: th' = dexp^{-1}_{-th}(W) */
        if (th) dexpinv(th + sp->seg_t[s], -1.0, r, o); else memcpy(o, r, 3 * sizeof(double));
        break;
      default: /* spatial rate w: ph' = dexp^{-1}_{ph}(w) */
        if (th) dexpinv(th + sp->seg_t[s], 1.0, r, o); else memcpy(o, r, 3 * sizeof(double));
    }
  }
  return 0;
}

/* Cable directions back to |q| = 1 and w . q = 0: removes rounding drift (O(h^{p+1}) at most). */
static void clean(const lrk_spec *sp, double *y) {
  for (int s = 0; s < sp->nseg; s++) {
    if (sp->seg_kind[s] != SEG_DIRECTION) continue;
    double *q = y + sp->seg_x[s], *w = y + sp->seg_rate[s];
    double n = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
    for (int i = 0; i < 3; i++) q[i] /= n;
    double d = w[0] * q[0] + w[1] * q[1] + w[2] * q[2];
    for (int i = 0; i < 3; i++) w[i] -= d * q[i];
  }
}

static int any_negative(const double *v, int n) {
  for (int i = 0; i < n; i++)
    if (v[i] < 0) return 1;
  return 0;
}

static int all_finite(const double *v, int n) {
  for (int i = 0; i < n; i++)
    if (!isfinite(v[i])) return 0;
  return 1;
}

/* Scale of each local coordinate: atol + rtol |x| for vectors, atol + rtol for groups (entries of size 1). */
static void make_scale(lrk_t *S, const double *x0, const double *x1) {
  const lrk_spec *sp = S->sp;
  for (int s = 0; s < sp->nseg; s++)
    for (int j = 0; j < (sp->seg_kind[s] == SEG_VECTOR ? sp->seg_n[s] : 3); j++) {
      double m = 1.0;
      if (sp->seg_kind[s] == SEG_VECTOR) {
        double a = fabs(x0[sp->seg_x[s] + j]), b = x1 ? fabs(x1[sp->seg_x[s] + j]) : a;
        m = a > b ? a : b;
      }
      S->scale[sp->seg_t[s] + j] = sp->atol + sp->rtol * m;
    }
}

static double rms(const lrk_t *S, const double *v) {
  double acc = 0;
  for (int i = 0; i < S->sp->nt; i++) acc += (v[i] / S->scale[i]) * (v[i] / S->scale[i]);
  return sqrt(acc / S->sp->nt);
}

void lrk_free(lrk_t *S) {
  if (!S) return;
  if (S->sp && S->sp->release) ((cs_release_t)S->sp->release)(S->mem);
  free(S->arg); free(S->res); free(S->iw); free(S->w);
  free(S->x); free(S->xn); free(S->y); free(S->xdot); free(S->th); free(S->fv);
  free(S->K); free(S->F); free(S->scale); free(S->g_eval); free(S->g_new);
  free(S);
}

/* Start at (t0, x0); h_init <= 0 picks the first step as Hairer & Wanner (II.4) do. NULL if out of memory. */
lrk_t *lrk_new(const lrk_spec *sp, double t0, const double *x0) {
  lrk_t *S = calloc(1, sizeof(lrk_t));
  if (!S) return NULL;
  S->sp = sp;
  cs_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
  ((cs_work_t)sp->work)(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg < sp->n_in) sz_arg = sp->n_in;
  if (sz_res < sp->n_out) sz_res = sp->n_out;
  int nk = sp->stages + 1 + sp->n_extra;
  S->arg = calloc(sz_arg, sizeof(double *));
  S->res = calloc(sz_res, sizeof(double *));
  S->iw = calloc(sz_iw + 1, sizeof(cs_int));
  S->w = calloc(sz_w + 1, sizeof(double));
  S->x = calloc(sp->nx, sizeof(double));
  S->xn = calloc(sp->nx, sizeof(double));
  S->y = calloc(sp->nx, sizeof(double));
  S->xdot = calloc(sp->nx, sizeof(double));
  S->th = calloc(sp->nt, sizeof(double));
  S->fv = calloc(sp->nt, sizeof(double));
  S->K = calloc((size_t)nk * sp->nt, sizeof(double));
  S->F = calloc((size_t)(3 + sp->n_dense) * sp->nt, sizeof(double));
  S->scale = calloc(sp->nt, sizeof(double));
  S->g_eval = calloc(sp->n_guard + 1, sizeof(double));
  S->g_new = calloc(sp->n_guard + 1, sizeof(double));
  if (!(S->arg && S->res && S->iw && S->w && S->x && S->xn && S->y && S->xdot && S->th && S->fv && S->K && S->F
        && S->scale && S->g_eval && S->g_new)) {
    S->sp = NULL; /* nothing checked out yet */
    lrk_free(S);
    return NULL;
  }
  S->mem = sp->checkout ? ((cs_checkout_t)sp->checkout)() : 0;
  memcpy(S->x, x0, sizeof(double) * sp->nx);
  S->t = t0;
  S->err_old = 1e-4;
  S->window_attempts = sp->stall_attempts0;
  S->window_t = sp->stall_t0;
  S->stop_index = -1;
  double mm;
  if (!all_finite(x0, sp->nx) || rate(S, S->x, NULL, S->K, &mm) || !all_finite(S->K, sp->nt)) {
    S->status = LRK_NONFINITE;
    S->stop_t = t0;
    return S;
  }
  if (sp->h_init > 0 || !sp->adaptive) {
    S->h = sp->h_init;
  } else { /* Hairer's initial step, in the local coordinates */
    make_scale(S, S->x, NULL);
    double d1 = rms(S, S->K), d0 = 0;
    for (int i = 0; i < sp->nx; i++) {
      double v = S->x[i] / (sp->atol + sp->rtol * fabs(S->x[i]));
      d0 += v * v;
    }
    d0 = sqrt(d0 / sp->nx);
    double h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    if (h0 > sp->h_max) h0 = sp->h_max;
    for (int i = 0; i < sp->nt; i++) S->th[i] = h0 * S->K[i];
    retract(sp, S->x, S->th, S->y);
    double *f1 = S->K + sp->nt; /* scratch row */
    if (rate(S, S->y, S->th, f1, &mm) || !all_finite(f1, sp->nt)) {
      S->h = h0;
    } else {
      for (int i = 0; i < sp->nt; i++) f1[i] -= S->K[i];
      double d2 = rms(S, f1) / h0, m = d1 > d2 ? d1 : d2;
      double h1 = m <= 1e-15 ? fmax(1e-6, h0 * 1e-3) : pow(0.01 / m, sp->err_exponent);
      S->h = fmin(100 * h0, h1);
    }
  }
  if (S->h > sp->h_max) S->h = sp->h_max;
  S->h_free = S->h; /* a run whose every step the segment's end cuts hands on the step it started with */
  if (!(S->h > 0) || !isfinite(S->h)) { /* a NaN step would only be rejected until the stall window ends */
    S->status = LRK_NONFINITE;
    S->stop_t = t0;
  }
  return S;
}

/* One attempt from (t, x) with step h: stages, y_new in xn, K[s] = FSAL rate; returns the error norm. */
static double attempt(lrk_t *S, double h, double *min_mu_new) {
  const lrk_spec *sp = S->sp;
  int nt = sp->nt, s = sp->stages;
  double mm;
  for (int st = 1; st < s; st++) {
    memset(S->th, 0, sizeof(double) * nt);
    for (int j = 0; j < st; j++) {
      double a = sp->A[st * s + j] * h;
      if (a != 0)
        for (int i = 0; i < nt; i++) S->th[i] += a * S->K[j * nt + i];
    }
    retract(sp, S->x, S->th, S->y);
    if (rate(S, S->y, S->th, S->K + st * nt, &mm)) return NAN;
  }
  memset(S->th, 0, sizeof(double) * nt);
  for (int j = 0; j < s; j++)
    for (int i = 0; i < nt; i++) S->th[i] += h * sp->B[j] * S->K[j * nt + i];
  retract(sp, S->x, S->th, S->xn);
  clean(sp, S->xn);
  if (rate(S, S->xn, S->th, S->K + s * nt, min_mu_new)) return NAN;
  if (sp->n_guard > 0) memcpy(S->g_new, S->g_eval, sizeof(double) * sp->n_guard);
  if (!all_finite(S->K, (s + 1) * nt) || !all_finite(S->xn, sp->nx)) return NAN;
  if (!sp->adaptive) return 0.0;
  make_scale(S, S->x, S->xn);
  double e5 = 0, e3 = 0;
  for (int i = 0; i < nt; i++) {
    double a5 = 0, a3 = 0;
    for (int j = 0; j <= s; j++) {
      a5 += sp->E5[j] * S->K[j * nt + i];
      a3 += sp->E3[j] * S->K[j * nt + i];
    }
    a5 /= S->scale[i];
    a3 /= S->scale[i];
    e5 += a5 * a5;
    e3 += a3 * a3;
  }
  if (e5 == 0 && e3 == 0) return 0.0;
  return fabs(h) * e5 / sqrt((e5 + 0.01 * e3) * nt);
}

/* Dense output of the accepted step (x -> xn, step h): fills F so that theta(sigma) can be evaluated. */
static int dense_prepare(lrk_t *S, double h) {
  const lrk_spec *sp = S->sp;
  int nt = sp->nt, s = sp->stages, nk = s + 1 + sp->n_extra;
  double mm;
  for (int e = 0; e < sp->n_extra; e++) {
    int row = s + 1 + e;
    memset(S->fv, 0, sizeof(double) * nt);
    for (int j = 0; j < row; j++) {
      double a = sp->A_extra[e * nk + j] * h;
      if (a != 0)
        for (int i = 0; i < nt; i++) S->fv[i] += a * S->K[j * nt + i];
    }
    retract(sp, S->x, S->fv, S->y);
    if (rate(S, S->y, S->fv, S->K + row * nt, &mm)) return 1;
  }
  double *F = S->F, *K0 = S->K, *Kn = S->K + s * nt, *D = S->th; /* th still holds the step's increment */
  for (int i = 0; i < nt; i++) {
    F[i] = D[i];
    F[nt + i] = h * K0[i] - D[i];
    F[2 * nt + i] = 2 * D[i] - h * (Kn[i] + K0[i]);
  }
  for (int r = 0; r < sp->n_dense; r++)
    for (int i = 0; i < nt; i++) {
      double acc = 0;
      for (int j = 0; j < nk; j++) acc += sp->D[r * nk + j] * S->K[j * nt + i];
      F[(3 + r) * nt + i] = h * acc;
    }
  return 0;
}

static void dense_eval(lrk_t *S, double sigma, double *out) {
  const lrk_spec *sp = S->sp;
  int nt = sp->nt, nF = 3 + sp->n_dense;
  for (int i = 0; i < nt; i++) {
    double v = 0;
    for (int r = nF - 1, c = 0; r >= 0; r--, c++) {
      v += S->F[r * nt + i];
      v *= (c % 2 == 0) ? sigma : 1 - sigma;
    }
    S->fv[i] = v;
  }
  retract(sp, S->x, S->fv, out);
  clean(sp, out);
}

/* The session stops with status at time t; returns the status. */
static int stop(lrk_t *S, int status, double t) {
  S->status = status;
  S->stop_t = t;
  return status;
}

/* The record grid of one lrk_advance call: times t[*next .. n-1] to come, rows of x and tout to fill. */
typedef struct {
  const double *t;
  long n, *next;
  double *x, *tout;
} lrk_rec;

/*
 * Records the grid times that the accepted step (t, x) -> (t_new, xn) of size h passes: those up to t_new,
 * or, when an event cuts the step at *t_cut (t_cut not NULL), those before it.  The fixed method records its
 * step end; the adaptive one evaluates the dense output (prepared on first need, so that a step without a
 * record time pays nothing; an event's was prepared to locate it).  Returns 1 if the dense output fails.
 */
static int record_step(lrk_t *S, const lrk_rec *R, double h, double t_new, const double *t_cut) {
  const lrk_spec *sp = S->sp;
  int prepared = t_cut != NULL;
  while (*R->next < R->n) {
    long j = *R->next;
    double tr = R->t[j], *dst = R->x + (size_t)j * sp->nx;
    if (t_cut ? !(tr < *t_cut) : !(tr <= t_new * (1 + 1e-15) + 1e-300)) break;
    if (!t_cut && (!sp->adaptive || tr >= t_new)) {
      memcpy(dst, S->xn, sizeof(double) * sp->nx);
      R->tout[j] = sp->adaptive ? tr : t_new;
    } else {
      if (!prepared && dense_prepare(S, h)) return 1;
      prepared = 1;
      dense_eval(S, (tr - S->t) / h, dst);
      R->tout[j] = tr;
    }
    (*R->next)++;
  }
  return 0;
}

/*
 * A guard turned negative inside the accepted step of size h: bisects the dense output for its first root
 * (to event_tol in t), records the grid up to it, and stops there with LRK_EVENT, the most negative guard
 * and the state at the root (in y).
 */
static int locate_event(lrk_t *S, const lrk_rec *R, double h) {
  const lrk_spec *sp = S->sp;
  double lo = 0.0, hi = 1.0, mm;
  if (dense_prepare(S, h)) return stop(S, LRK_FAILED, S->t);
  while ((hi - lo) * h > sp->event_tol) {
    double mid = 0.5 * (lo + hi);
    dense_eval(S, mid, S->y);
    if (evaluate(S, S->y, &mm)) return stop(S, LRK_FAILED, S->t);
    if (any_negative(S->g_eval, sp->n_guard)) hi = mid; else lo = mid;
  }
  double t_ev = S->t + hi * h;
  if (record_step(S, R, h, t_ev, &t_ev)) return stop(S, LRK_FAILED, S->t);
  dense_eval(S, hi, S->y);
  if (evaluate(S, S->y, &mm)) return stop(S, LRK_FAILED, S->t);
  int worst = 0;
  for (int g = 1; g < sp->n_guard; g++)
    if (S->g_eval[g] < S->g_eval[worst]) worst = g;
  S->n_accept++;
  S->stop_index = worst;
  S->stop_value = S->g_eval[worst];
  return stop(S, LRK_EVENT, t_ev);
}

/*
 * The stops met before an attempt of size h (last: the one that ends at t_end), which it counts: a step
 * below h_min (a collapse, or non-finite if that is what shrank it), and a stall window of attempts that
 * advanced t by less than stall_min_dt.  Returns the status (LRK_RUNNING: go on).
 */
static int check_before_attempt(lrk_t *S, double h, int last) {
  const lrk_spec *sp = S->sp;
  if (sp->adaptive && h < sp->h_min && !last) return stop(S, S->last_nonfinite ? LRK_NONFINITE : LRK_COLLAPSE, S->t);
  if (++S->window_attempts >= sp->stall_window && sp->stall_window > 0) {
    if (S->t - S->window_t < sp->stall_min_dt) return stop(S, LRK_STALLED, S->t);
    S->window_attempts = 0;
    S->window_t = S->t;
  }
  return LRK_RUNNING;
}

/*
 * The stops that judge the accepted step's new state xn at t_new, whose min |mu| is mm_new: a singular
 * command and a divergence bound.  The state is not kept (the run ends at (t, x)); y holds it for the message.
 */
static int check_new_state(lrk_t *S, double t_new, double mm_new) {
  const lrk_spec *sp = S->sp;
  int nx = sp->nx;
  if (!(mm_new >= sp->min_mu)) {
    S->stop_value = mm_new;
    memcpy(S->y, S->xn, sizeof(double) * nx);
    return stop(S, LRK_SINGULAR, t_new);
  }
  for (int i = 0; i < nx; i++)
    if (fabs(S->xn[i]) > sp->bound[i]) {
      S->stop_index = i;
      S->stop_value = S->xn[i];
      memcpy(S->y, S->xn, sizeof(double) * nx);
      return stop(S, LRK_BOUND, t_new);
    }
  return LRK_RUNNING;
}

/*
 * Hairer's step-size controller (PI, Lund-stabilised) after an attempt of size h with error norm err:
 * sets the next h and returns 1 if the step is accepted.  A non-finite err is a rejection with the
 * smallest factor (the caller stops the fixed method at it).
 */
static int control_step(lrk_t *S, double h, double err) {
  const lrk_spec *sp = S->sp;
  if (!isfinite(err)) {
    S->last_nonfinite = 1;
    S->n_reject++;
    S->rejected_last = 1;
    S->h = h * sp->fac_min;
    return 0;
  }
  if (sp->adaptive) {
    double fac11 = pow(err, sp->err_exponent - sp->beta * 0.2); /* Hairer's expo1 */
    if (err > 1.0) {
      double f = fac11 / sp->safety;
      if (f > 1 / sp->fac_min) f = 1 / sp->fac_min;
      S->h = h / f;
      S->n_reject++;
      S->rejected_last = 1;
      S->last_nonfinite = 0;
      return 0;
    }
    double f = fac11 / pow(S->err_old, sp->beta) / sp->safety;
    if (f < 1 / sp->fac_max) f = 1 / sp->fac_max;
    if (f > 1 / sp->fac_min) f = 1 / sp->fac_min;
    double h_new = h / f;
    if (S->rejected_last && h_new > h) h_new = h;
    S->err_old = err > 1e-4 ? err : 1e-4;
    S->h = h_new > sp->h_max ? sp->h_max : h_new;
  } else {
    S->h = sp->h_init;
  }
  S->rejected_last = 0;
  S->last_nonfinite = 0;
  return 1;
}

/* Moves the session to the accepted step's end (t_new, xn); FSAL: the new point's rate starts the next step. */
static void step_to(lrk_t *S, double t_new) {
  const lrk_spec *sp = S->sp;
  int nt = sp->nt, s = sp->stages;
  memcpy(S->x, S->xn, sizeof(double) * sp->nx);
  S->t = t_new;
  memcpy(S->K, S->K + s * nt, sizeof(double) * nt);
  for (int g = 0; g < sp->nseg; g++) /* K[s] is dexp^{-1}_theta(f): the group rows at theta = 0 */
    if (sp->seg_kind[g] != SEG_VECTOR) memcpy(S->K + sp->seg_t[g], S->x + sp->seg_rate[g], 3 * sizeof(double));
}

/*
 * Advance towards t_end (<= t_final) for at most max_attempts attempts.  Record times rec_t[*rec_next ..
 * n_rec-1] passed on the way are written to rec_x (row j: the state at rec_tout[j]).  Returns the status:
 * LRK_RUNNING (budget used, call again), LRK_DONE (t_final reached) or a stop.
 */
int lrk_advance(lrk_t *S, double t_end, long max_attempts, const double *rec_t, long n_rec, long *rec_next,
                double *rec_x, double *rec_tout) {
  const lrk_spec *sp = S->sp;
  const lrk_rec R = {rec_t, n_rec, rec_next, rec_x, rec_tout};
  if (S->status != LRK_RUNNING) return S->status;
  for (long a = 0; a < max_attempts; a++) {
    if (S->t >= t_end) return t_end >= sp->t_final ? (S->status = LRK_DONE) : LRK_RUNNING;
    double h = S->h, left = t_end - S->t;
    int last = h >= left * (1 - 1e-12);
    if (last) h = left;
    if (check_before_attempt(S, h, last)) return S->status;
    double mm_new = INFINITY, err = attempt(S, h, &mm_new);
    if (!isfinite(err) && !sp->adaptive) return stop(S, LRK_NONFINITE, S->t + h); /* a fixed h cannot shrink */
    if (!control_step(S, h, err)) continue;
    double t_new = last ? t_end : S->t + h;
    if (sp->n_guard > 0 && sp->adaptive && any_negative(S->g_new, sp->n_guard)) return locate_event(S, &R, h);
    if (check_new_state(S, t_new, mm_new)) return S->status;
    S->n_accept++;
    if (record_step(S, &R, h, t_new, NULL)) return stop(S, LRK_FAILED, S->t);
    if (!last) S->h_free = S->h;
    step_to(S, t_new);
  }
  if (S->t >= t_end && t_end >= sp->t_final) S->status = LRK_DONE;
  return S->status;
}

/* Read-outs for Python (no struct mirroring needed for the session). */
double lrk_t_now(const lrk_t *S) { return S->t; }
const double *lrk_x_now(const lrk_t *S) { return S->x; }
const double *lrk_x_stop(const lrk_t *S) { return S->y; }
double lrk_stop_t(const lrk_t *S) { return S->stop_t; }
double lrk_stop_value(const lrk_t *S) { return S->stop_value; }
int lrk_stop_index(const lrk_t *S) { return S->stop_index; }
int lrk_status(const lrk_t *S) { return S->status; }
/* The step a continuation should start with: the controller's proposal after the last step that the segment's
   end did not cut (a cut step's proposal only reflects the cut), else the step the session started with. */
double lrk_h_next(const lrk_t *S) { return S->h_free; }
void lrk_counts(const lrk_t *S, long *out) {
  out[0] = S->n_eval;
  out[1] = S->n_accept;
  out[2] = S->n_reject;
}
/* The stall window in progress, for a restart to carry on (lrk_spec's stall_attempts0, stall_t0). */
void lrk_stall_window(const lrk_t *S, long *attempts, double *t_start) {
  *attempts = S->window_attempts;
  *t_start = S->window_t;
}

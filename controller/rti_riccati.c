/* Size-specialised real-time iteration: CasADi-generated QP blocks + a primal-dual interior
   point method on the stage-wise QP with a Riccati recursion (Mehrotra predictor-corrector).

   Template: ``controller.rti_riccati`` prepends ``#define NH <N>`` and compiles this file with
   the generated ``nmpc_rti_casadi.c`` (-O3 -march=native). NXS = 8 states, NUS = 4 inputs,
   NH stages are compile-time constants, so every loop has a fixed trip count.

   The QP (in the step d = w_new - w, stage k = 0..NH-1, x_0 = 0 fixed):
     min  sum_k 1/2 u_k' R u_k + r_k' u_k + sum_{k=1..NH} 1/2 x_k' Q_k x_k + q_k' x_k
     s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,  lbu_k <= u_k <= ubu_k,  g' u_0 >= lg  (one row)
   with R = diag(R2) (constant), Q_NH = QN, q_NH = qN. No state bounds.

   Interior point: slacks t >= 0 and multipliers lam >= 0 for each inequality (lower and upper
   input bounds, the (1d) row); each iteration computes the residuals
     res_stat (gradient of the Lagrangian), res_eq (dynamics), res_ineq (c(z) - t),
     res_comp (lam .* t)
   and stops when max|res_stat| <= tol[0], max|res_eq| <= tol[1], max|res_ineq| <= tol[2] and
   max(lam .* t) <= tol[3] (HPIPM's absolute residual test with the same four tolerances).
   Status codes are HPIPM's: 0 converged, 1 iteration limit, 2 step length below 1e-12,
   3 NaN. Initialisation as HPIPM's cold start: d = 0, pi = 0, every slack at least 0.1 (an
   input bound closer than that moves u inside), lam = mu0 / t.

   The Newton system eliminates t and lam: each inequality adds (lam/t) d d' to the Hessian of
   its stage (diagonal for boxes, g g' lam/t on R_0) and a gradient term; the remaining
   equality-constrained LQ problem is solved with the classical Riccati recursion (one
   factorisation per iteration, two back-substitutions: predictor and corrector). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "nmpc_rti_casadi.c"
#include "rti_work.h"

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif
#define NXS 8
#define NUS 4
#define NB (2 * NUS) /* box rows per stage: lower then upper */
#define THR0 1e-1
#define ALPHA_MIN 1e-12
/* step-length fraction for near-full steps: the adaptive rule 0.99 (1 - a) + STEP_FRAC a of
   HPIPM (0.9999999); 0.995 / 0.999 / 0.9995 fixed fractions measured worse (docs/design.md) */
#define STEP_FRAC 0.9999999
#define MAXD(a, b) ((b) > (a) ? (b) : (a))
#define MIND(a, b) ((b) < (a) ? (b) : (a))

typedef struct {
  double u_max[NUS], R2[NUS];
  int ng0, off_g, iter_max;
  double tol[4], mu0;
  /* generated-function work */
  rti_fn_work f, c; /* nmpc_rti_data, nmpc_rti_cost */
  /* QP data (column-major, as generated) */
  double A[NH][NXS * NXS], B[NH][NXS * NUS], b[NH][NXS], Q[NH][NXS * NXS], q[NH][NXS];
  double r[NH][NUS], QN[NXS * NXS], qN[NXS], J;
  double lb[NH][NUS], ub[NH][NUS], g[NUS], lg;
  /* iterate */
  double u[NH][NUS], x[NH + 1][NXS], pi[NH][NXS];
  double t[NH][NB], lam[NH][NB], tg, lamg;
  /* residuals */
  double ru[NH][NUS], rx[NH + 1][NXS], re[NH][NXS], rt[NH][NB], rtg;
  /* Riccati factorisation: P_k (k = 1..NH), chol(Rb_k) (lower, col-major), K_k (4 x 8) */
  double P[NH + 1][NXS * NXS], L[NH][NUS * NUS], Li[NH][NUS], K[NH][NUS * NXS];
  double hd[NH][NUS]; /* barrier diagonal lam/t per input */
  double ti[NH][NB];  /* 1 / t of the current iterate */
  double hg;          /* lam_g / t_g */
  /* Riccati vectors and the step */
  double p[NH + 1][NXS], gu[NH][NUS], gx[NH + 1][NXS];
  double du[NH][NUS], dx[NH + 1][NXS], dpi[NH][NXS], dt[NH][NB], dlam[NH][NB], dtg, dlamg;
  double dt_aff[NH][NB], dlam_aff[NH][NB], dtg_aff, dlamg_aff;
  /* auxiliary law (nmpc_ric_set_aux): -F^-1 S, F^-1, F^-1 S, F' (row-major), alpha1, alpha2 */
  double nfs[NUS * NUS], fi[NUS * NUS], fs[NUS * NUS], ft[NUS * NUS], al1, al2;
  int off_wind, has_aux;
} ric_t;

static double now_s(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* ------------------------------------------------------------- small fixed-size kernels */

/* lower Cholesky of the 4 x 4 SPD matrix a (col-major) into l, the inverse diagonal into li;
   0 on success */
static int chol4(const double *a, double *l, double *li) {
  int i, j, k;
  for (j = 0; j < NUS; ++j) {
    double d = a[j * NUS + j];
    for (k = 0; k < j; ++k) d -= l[k * NUS + j] * l[k * NUS + j];
    if (!(d > 0.0)) return 1;
    d = sqrt(d);
    l[j * NUS + j] = d;
    li[j] = 1.0 / d;
    for (i = j + 1; i < NUS; ++i) {
      double s = a[j * NUS + i];
      for (k = 0; k < j; ++k) s -= l[k * NUS + i] * l[k * NUS + j];
      l[j * NUS + i] = s * li[j];
    }
    for (i = 0; i < j; ++i) l[j * NUS + i] = 0.0;
  }
  return 0;
}

/* v <- (L L')^{-1} v for a 4-vector (li: the inverse diagonal of L) */
static inline void cholsolve4(const double *l, const double *li, double *v) {
  int i, k;
  for (i = 0; i < NUS; ++i) {
    double s = v[i];
    for (k = 0; k < i; ++k) s -= l[k * NUS + i] * v[k];
    v[i] = s * li[i];
  }
  for (i = NUS - 1; i >= 0; --i) {
    double s = v[i];
    for (k = i + 1; k < NUS; ++k) s -= l[i * NUS + k] * v[k];
    v[i] = s * li[i];
  }
}

/* ------------------------------------------------------------- interior point pieces */

/* residuals at the current iterate; returns max norms in res[4] */
static void residuals(ric_t *s, double *res) {
  int k, i, j;
  double ms = 0.0, me = 0.0, mi = 0.0, mc = 0.0, sum = 0.0;
  for (k = 0; k < NH; ++k) {
    const double *B = s->B[k], *A = s->A[k];
    double *ru = s->ru[k];
    /* res_stat_u = R u + r + B' pi - lam_l + lam_u (- g lam_g at k = 0) */
    for (j = 0; j < NUS; ++j) {
      double v = s->R2[j] * s->u[k][j] + s->r[k][j] - s->lam[k][j] + s->lam[k][NUS + j];
      for (i = 0; i < NXS; ++i) v += B[j * NXS + i] * s->pi[k][i];
      ru[j] = v;
    }
    if (k == 0 && s->ng0)
      for (j = 0; j < NUS; ++j) ru[j] -= s->g[j] * s->lamg;
    /* res_eq = A x_k + B u_k + b - x_{k+1} */
    for (i = 0; i < NXS; ++i) {
      double v = s->b[k][i] - s->x[k + 1][i];
      for (j = 0; j < NUS; ++j) v += B[j * NXS + i] * s->u[k][j];
      if (k > 0)
        for (j = 0; j < NXS; ++j) v += A[j * NXS + i] * s->x[k][j];
      s->re[k][i] = v;
    }
    /* res_ineq = c(u) - t; res_comp = lam t */
    for (j = 0; j < NUS; ++j) {
      s->rt[k][j] = s->u[k][j] - s->lb[k][j] - s->t[k][j];
      s->rt[k][NUS + j] = s->ub[k][j] - s->u[k][j] - s->t[k][NUS + j];
    }
    for (j = 0; j < NUS; ++j) { ms = MAXD(ms, fabs(ru[j])); sum += ru[j]; }
    for (i = 0; i < NXS; ++i) { me = MAXD(me, fabs(s->re[k][i])); sum += s->re[k][i]; }
    for (j = 0; j < NB; ++j) {
      const double c = s->lam[k][j] * s->t[k][j];
      mi = MAXD(mi, fabs(s->rt[k][j]));
      mc = MAXD(mc, c);
      sum += s->rt[k][j] + c;
    }
  }
  /* res_stat_x_k = Q_k x_k + q_k + A_k' pi_k - pi_{k-1}, k = 1..NH (A_NH' pi_NH absent) */
  for (k = 1; k <= NH; ++k) {
    const double *Q = k < NH ? s->Q[k] : s->QN, *q = k < NH ? s->q[k] : s->qN;
    double *rx = s->rx[k];
    for (i = 0; i < NXS; ++i) {
      double v = q[i] - s->pi[k - 1][i];
      for (j = 0; j < NXS; ++j) v += Q[j * NXS + i] * s->x[k][j];
      if (k < NH)
        for (j = 0; j < NXS; ++j) v += s->A[k][i * NXS + j] * s->pi[k][j];
      rx[i] = v;
      ms = MAXD(ms, fabs(v));
      sum += v;
    }
  }
  if (s->ng0) {
    double c = -s->lg;
    for (j = 0; j < NUS; ++j) c += s->g[j] * s->u[0][j];
    s->rtg = c - s->tg;
    mi = MAXD(mi, fabs(s->rtg));
    mc = MAXD(mc, s->lamg * s->tg);
    sum += s->rtg + s->lamg * s->tg;
  }
  /* the maxima skip NaN; the plain sum of every residual carries any NaN/Inf */
  if (!isfinite(sum)) ms = NAN;
  res[0] = ms; res[1] = me; res[2] = mi; res[3] = mc;
}

/* Riccati factorisation with the barrier Hessian of the current iterate */
static int factorize(ric_t *s) {
  int k, i, j, m;
  double PB[NXS * NUS], PA[NXS * NXS], Rb[NUS * NUS], Sb[NUS * NXS];
  for (k = 0; k < NH; ++k) {
    for (j = 0; j < NB; ++j) s->ti[k][j] = 1.0 / s->t[k][j];
    for (j = 0; j < NUS; ++j)
      s->hd[k][j] = s->lam[k][j] * s->ti[k][j] + s->lam[k][NUS + j] * s->ti[k][NUS + j];
  }
  s->hg = s->ng0 ? s->lamg / s->tg : 0.0;
  memcpy(s->P[NH], s->QN, sizeof(s->QN));
  for (k = NH - 1; k >= 0; --k) {
    const double *P = s->P[k + 1], *A = s->A[k], *B = s->B[k];
    /* PB = P B (8 x 4) */
    for (j = 0; j < NUS; ++j)
      for (i = 0; i < NXS; ++i) {
        double v = 0.0;
        for (m = 0; m < NXS; ++m) v += P[m * NXS + i] * B[j * NXS + m];
        PB[j * NXS + i] = v;
      }
    /* Rb = R + H_barrier + B' P B */
    for (j = 0; j < NUS; ++j)
      for (i = 0; i < NUS; ++i) {
        double v = 0.0;
        for (m = 0; m < NXS; ++m) v += B[i * NXS + m] * PB[j * NXS + m];
        Rb[j * NUS + i] = v;
      }
    for (j = 0; j < NUS; ++j) Rb[j * NUS + j] += s->R2[j] + s->hd[k][j];
    if (k == 0 && s->ng0)
      for (j = 0; j < NUS; ++j)
        for (i = 0; i < NUS; ++i) Rb[j * NUS + i] += s->hg * s->g[i] * s->g[j];
    if (chol4(Rb, s->L[k], s->Li[k])) return 1;
    if (k == 0) break; /* x_0 is fixed: no feedback, no P_0 */
    /* PA = P A, Sb = B' P A = PB' A (4 x 8) */
    for (j = 0; j < NXS; ++j)
      for (i = 0; i < NXS; ++i) {
        double v = 0.0;
        for (m = 0; m < NXS; ++m) v += P[m * NXS + i] * A[j * NXS + m];
        PA[j * NXS + i] = v;
      }
    for (j = 0; j < NXS; ++j)
      for (i = 0; i < NUS; ++i) {
        double v = 0.0;
        for (m = 0; m < NXS; ++m) v += PB[i * NXS + m] * A[j * NXS + m];
        Sb[j * NUS + i] = v;
      }
    /* K = -Rb^{-1} Sb */
    for (j = 0; j < NXS; ++j) {
      double col[NUS];
      for (i = 0; i < NUS; ++i) col[i] = Sb[j * NUS + i];
      cholsolve4(s->L[k], s->Li[k], col);
      for (i = 0; i < NUS; ++i) s->K[k][j * NUS + i] = -col[i];
    }
    /* P_k = Q_k + A' P A + Sb' K (symmetric: lower triangle computed, then mirrored) */
    {
      double *Pk = s->P[k];
      const double *Q = s->Q[k], *K = s->K[k];
      for (j = 0; j < NXS; ++j)
        for (i = j; i < NXS; ++i) {
          double v = Q[j * NXS + i];
          for (m = 0; m < NXS; ++m) v += A[i * NXS + m] * PA[j * NXS + m];
          for (m = 0; m < NUS; ++m) v += Sb[i * NUS + m] * K[j * NUS + m];
          Pk[j * NXS + i] = v;
          Pk[i * NXS + j] = v;
        }
    }
  }
  return 0;
}

/* gradients of the LQ problem from the residuals and the complementarity right-hand side
   rc (lam t + corrector - sigma mu): g~ = res_stat + sum_i d_i (rc_i + lam_i res_ineq_i) / t_i */
static void lq_gradients(ric_t *s, const double (*rc)[NB], double rcg) {
  int k, j;
  for (k = 0; k < NH; ++k)
    for (j = 0; j < NUS; ++j) {
      const int l = j, u = NUS + j;
      s->gu[k][j] = s->ru[k][j] + (rc[k][l] + s->lam[k][l] * s->rt[k][l]) * s->ti[k][l]
                    - (rc[k][u] + s->lam[k][u] * s->rt[k][u]) * s->ti[k][u];
    }
  if (s->ng0) {
    double c = (rcg + s->lamg * s->rtg) / s->tg;
    for (j = 0; j < NUS; ++j) s->gu[0][j] += s->g[j] * c;
  }
  for (k = 1; k <= NH; ++k) memcpy(s->gx[k], s->rx[k], sizeof(s->gx[k]));
}

/* back-substitution and forward pass: the Newton step (du, dx, dpi, dt, dlam) for the
   gradients in gu/gx, the dynamics residual and rc (see lq_gradients) */
static void lq_solve(ric_t *s, const double (*rc)[NB], double rcg, int with_dual) {
  int k, i, j;
  double kff[NH][NUS];
  memcpy(s->p[NH], s->gx[NH], sizeof(s->p[NH]));
  for (k = NH - 1; k >= 0; --k) {
    const double *P = s->P[k + 1], *A = s->A[k], *B = s->B[k];
    double pb[NXS], rb[NUS];
    /* pb = p_{k+1} + P_{k+1} b~ with b~ = res_eq (the step must close the gap) */
    for (i = 0; i < NXS; ++i) {
      double v = s->p[k + 1][i];
      for (j = 0; j < NXS; ++j) v += P[j * NXS + i] * s->re[k][j];
      pb[i] = v;
    }
    for (j = 0; j < NUS; ++j) {
      double v = s->gu[k][j];
      for (i = 0; i < NXS; ++i) v += B[j * NXS + i] * pb[i];
      rb[j] = v;
    }
    for (j = 0; j < NUS; ++j) kff[k][j] = -rb[j];
    cholsolve4(s->L[k], s->Li[k], kff[k]);
    if (k == 0) break;
    /* p_k = g~x_k + A' pb + K' rb */
    for (i = 0; i < NXS; ++i) {
      double v = s->gx[k][i];
      for (j = 0; j < NXS; ++j) v += A[i * NXS + j] * pb[j];
      for (j = 0; j < NUS; ++j) v += s->K[k][i * NUS + j] * rb[j];
      s->p[k][i] = v;
    }
  }
  for (i = 0; i < NXS; ++i) s->dx[0][i] = 0.0;
  for (k = 0; k < NH; ++k) {
    const double *A = s->A[k], *B = s->B[k], *P = s->P[k + 1];
    for (j = 0; j < NUS; ++j) {
      double v = kff[k][j];
      if (k > 0)
        for (i = 0; i < NXS; ++i) v += s->K[k][i * NUS + j] * s->dx[k][i];
      s->du[k][j] = v;
    }
    for (i = 0; i < NXS; ++i) {
      double v = s->re[k][i];
      for (j = 0; j < NUS; ++j) v += B[j * NXS + i] * s->du[k][j];
      if (k > 0)
        for (j = 0; j < NXS; ++j) v += A[j * NXS + i] * s->dx[k][j];
      s->dx[k + 1][i] = v;
    }
    if (with_dual)
      for (i = 0; i < NXS; ++i) {
        double v = s->p[k + 1][i];
        for (j = 0; j < NXS; ++j) v += P[j * NXS + i] * s->dx[k + 1][j];
        s->dpi[k][i] = v;
      }
    /* dt = d' du + res_ineq;  dlam = -(rc + lam dt) / t */
    for (j = 0; j < NUS; ++j) {
      const int l = j, u = NUS + j;
      s->dt[k][l] = s->du[k][j] + s->rt[k][l];
      s->dt[k][u] = -s->du[k][j] + s->rt[k][u];
      s->dlam[k][l] = -(rc[k][l] + s->lam[k][l] * s->dt[k][l]) * s->ti[k][l];
      s->dlam[k][u] = -(rc[k][u] + s->lam[k][u] * s->dt[k][u]) * s->ti[k][u];
    }
  }
  if (s->ng0) {
    double gd = 0.0;
    for (j = 0; j < NUS; ++j) gd += s->g[j] * s->du[0][j];
    s->dtg = gd + s->rtg;
    s->dlamg = -(rcg + s->lamg * s->dtg) / s->tg;
  }
}

/* largest step lengths keeping t + ap dt >= 0 (primal) and lam + ad dlam >= 0 (dual), capped
   at NOT_BLOCKED (> 1) when no variable reaches its bound before that */
#define NOT_BLOCKED 2.0
static void max_step(const ric_t *s, double *ap, double *ad) {
  int k, j;
  double a = NOT_BLOCKED, b = NOT_BLOCKED;
  for (k = 0; k < NH; ++k)
    for (j = 0; j < NB; ++j) {
      const double ra = s->dt[k][j] < 0.0 ? -s->t[k][j] / s->dt[k][j] : NOT_BLOCKED;
      const double rb = s->dlam[k][j] < 0.0 ? -s->lam[k][j] / s->dlam[k][j] : NOT_BLOCKED;
      a = MIND(a, ra);
      b = MIND(b, rb);
    }
  if (s->ng0) {
    if (s->dtg < 0.0) a = MIND(a, -s->tg / s->dtg);
    if (s->dlamg < 0.0) b = MIND(b, -s->lamg / s->dlamg);
  }
  *ap = a;
  *ad = b;
}

static void init_iterate(ric_t *s) {
  int k, j;
  memset(s->u, 0, sizeof(s->u));
  memset(s->x, 0, sizeof(s->x));
  memset(s->pi, 0, sizeof(s->pi));
  for (k = 0; k < NH; ++k)
    for (j = 0; j < NUS; ++j) {
      double lb = s->lb[k][j], ub = s->ub[k][j], tl = -lb, tu = ub;
      if (tl < THR0) {
        if (tu < THR0) {
          s->u[k][j] = 0.5 * (lb + ub);
          tl = tu = THR0;
        } else {
          tl = THR0;
          s->u[k][j] = lb + THR0;
        }
      } else if (tu < THR0) {
        tu = THR0;
        s->u[k][j] = ub - THR0;
      }
      s->t[k][j] = tl;
      s->t[k][NUS + j] = tu;
      s->lam[k][j] = s->mu0 / tl;
      s->lam[k][NUS + j] = s->mu0 / tu;
    }
  if (s->ng0) {
    double c = -s->lg;
    for (j = 0; j < NUS; ++j) c += s->g[j] * s->u[0][j];
    s->tg = c < THR0 ? THR0 : c;
    s->lamg = s->mu0 / s->tg;
  }
}

/* The IPM on the loaded QP. iter: number of Newton steps taken; res: final max residuals. */
static int ipm_solve(ric_t *s, int *iter, double *res) {
  int it, k, j;
  const int nineq = NH * NB + (s->ng0 ? 1 : 0);
  double rc[NH][NB], rcg = 0.0;
  init_iterate(s);
  for (it = 0;; ++it) {
    double mu, ap, ad, mu_aff, sigma;
    residuals(s, res);
    *iter = it;
    if (!(isfinite(res[0]) && isfinite(res[1]) && isfinite(res[2]) && isfinite(res[3])))
      return 3;
    if (res[0] <= s->tol[0] && res[1] <= s->tol[1] && res[2] <= s->tol[2] &&
        res[3] <= s->tol[3])
      return 0;
    if (it >= s->iter_max) return 1;
    mu = 0.0;
    for (k = 0; k < NH; ++k)
      for (j = 0; j < NB; ++j) mu += s->lam[k][j] * s->t[k][j];
    if (s->ng0) mu += s->lamg * s->tg;
    mu /= nineq;
    if (factorize(s)) return 3;
    /* predictor (affine scaling): rc = lam t */
    for (k = 0; k < NH; ++k)
      for (j = 0; j < NB; ++j) rc[k][j] = s->lam[k][j] * s->t[k][j];
    if (s->ng0) rcg = s->lamg * s->tg;
    lq_gradients(s, (const double(*)[NB])rc, rcg);
    lq_solve(s, (const double(*)[NB])rc, rcg, 0);
    max_step(s, &ap, &ad);
    ap = MIND(ap, 1.0);
    ad = MIND(ad, 1.0);
    mu_aff = 0.0;
    for (k = 0; k < NH; ++k)
      for (j = 0; j < NB; ++j)
        mu_aff += (s->lam[k][j] + ad * s->dlam[k][j]) * (s->t[k][j] + ap * s->dt[k][j]);
    if (s->ng0) mu_aff += (s->lamg + ad * s->dlamg) * (s->tg + ap * s->dtg);
    mu_aff /= nineq;
    sigma = mu > 0.0 ? mu_aff / mu : 0.0;
    sigma = sigma * sigma * sigma;
    if (sigma > 1.0) sigma = 1.0;
    /* corrector: rc = lam t + dlam_aff dt_aff - sigma mu */
    for (k = 0; k < NH; ++k)
      for (j = 0; j < NB; ++j)
        rc[k][j] = s->lam[k][j] * s->t[k][j] + s->dlam[k][j] * s->dt[k][j] - sigma * mu;
    if (s->ng0) rcg = s->lamg * s->tg + s->dlamg * s->dtg - sigma * mu;
    lq_gradients(s, (const double(*)[NB])rc, rcg);
    lq_solve(s, (const double(*)[NB])rc, rcg, 1);
    max_step(s, &ap, &ad);
    /* separate primal and dual step lengths (as HPIPM's speed mode); when one is blocked
       (<= 1, also exactly 1: e.g. a (1d) row with g = 0, whose slack the full step would
       zero) both stop short of the boundary by HPIPM's adaptive fraction
       0.99 (1 - a) + STEP_FRAC a: short steps keep well inside, near-full steps nearly
       full */
    if (ap <= 1.0 || ad <= 1.0) {
      ap = MIND(ap, 1.0);
      ad = MIND(ad, 1.0);
      ap *= 0.99 * (1.0 - ap) + STEP_FRAC * ap;
      ad *= 0.99 * (1.0 - ad) + STEP_FRAC * ad;
    } else {
      ap = ad = 1.0;
    }
    if (!(isfinite(ap) && isfinite(ad))) return 3;
    if (ap < ALPHA_MIN || ad < ALPHA_MIN) {
      *iter = it + 1;
      return 2;
    }
    for (k = 0; k < NH; ++k) {
      for (j = 0; j < NUS; ++j) s->u[k][j] += ap * s->du[k][j];
      for (j = 0; j < NXS; ++j) {
        s->x[k + 1][j] += ap * s->dx[k + 1][j];
        s->pi[k][j] += ad * s->dpi[k][j];
      }
      for (j = 0; j < NB; ++j) {
        s->t[k][j] += ap * s->dt[k][j];
        s->lam[k][j] += ad * s->dlam[k][j];
      }
    }
    if (s->ng0) {
      s->tg += ap * s->dtg;
      s->lamg += ad * s->dlamg;
    }
  }
}

/* ------------------------------------------------------------- the driver (ctypes API) */

void nmpc_ric_free(ric_t *s) {
  if (!s) return;
  rti_fn_work_free(&s->f); rti_fn_work_free(&s->c);
  free(s);
}

/* N: must equal NH (checked: -3 = wrong size, NULL on allocation failure); R2: 2 delta
   diag(R) (4); tol: stat, eq, ineq, comp; mu0 > 0: initial barrier parameter */
ric_t *nmpc_ric_create(int N, int ng0, int off_g, const double *u_max, const double *R2,
                       int iter_max, const double *tol, double mu0) {
  ric_t *s;
  int i;
  if (N != NH) return NULL;
  s = (ric_t *)xcalloc(sizeof(ric_t));
  if (!s) return NULL;
  s->ng0 = ng0; s->off_g = off_g; s->iter_max = iter_max; s->mu0 = mu0 > 0 ? mu0 : 1e1;
  for (i = 0; i < NUS; ++i) { s->u_max[i] = u_max[i]; s->R2[i] = R2[i]; }
  for (i = 0; i < 4; ++i) s->tol[i] = tol[i];
  if (rti_fn_work_alloc(&s->f, nmpc_rti_data_work)
      || rti_fn_work_alloc(&s->c, nmpc_rti_cost_work)) {
    nmpc_ric_free(s);
    return NULL;
  }
  return s;
}

/* One RTI: w (in/out, 12N), p (in). info: [status, iterations, cost, res_stat, res_eq,
   res_ineq, res_comp, t_data, t_load, t_qp, t_cost] (times in s), as the HPIPM driver.
   Returns the IPM status (0 = success), -1 if the QP data are not finite, -2 if a generated
   function failed. */
int nmpc_ric_step(ric_t *s, double *w, const double *p, double *info) {
  int k, i, status, iter = 0;
  const int su = NUS + NXS;
  double res[4] = {0, 0, 0, 0}, t0 = now_s(), t1, t2, t3;
  for (i = 0; i < 11; ++i) info[i] = 0.0;
  info[2] = NAN;
  s->f.arg[0] = w; s->f.arg[1] = p;
  s->f.res[0] = &s->A[0][0]; s->f.res[1] = &s->B[0][0]; s->f.res[2] = &s->b[0][0];
  s->f.res[3] = &s->Q[0][0]; s->f.res[4] = &s->q[0][0]; s->f.res[5] = &s->r[0][0];
  s->f.res[6] = s->QN; s->f.res[7] = s->qN; s->f.res[8] = &s->J;
  if (nmpc_rti_data(s->f.arg, s->f.res, s->f.iw, s->f.w, 0)) return -2;
  for (k = 0; k < NH; ++k) {
    for (i = 0; i < NXS; ++i) if (!isfinite(s->b[k][i]) || !isfinite(s->q[k][i])) return -1;
    for (i = 0; i < NXS * NXS; ++i)
      if (!isfinite(s->A[k][i]) || !isfinite(s->Q[k][i])) return -1;
  }
  t1 = now_s();
  info[7] = t1 - t0;
  for (k = 0; k < NH; ++k)
    for (i = 0; i < NUS; ++i) {
      const double uk = w[k * su + i];
      s->lb[k][i] = -s->u_max[i] - uk;
      s->ub[k][i] = s->u_max[i] - uk;
    }
  if (s->ng0) {
    const double *g = p + s->off_g;
    s->lg = p[s->off_g + NUS];
    for (i = 0; i < NUS; ++i) {
      s->g[i] = g[i];
      s->lg -= g[i] * w[i];
    }
  }
  t2 = now_s();
  info[8] = t2 - t1;
  status = ipm_solve(s, &iter, res);
  t3 = now_s();
  info[9] = t3 - t2;
  info[0] = status; info[1] = iter;
  for (i = 0; i < 4; ++i) info[3 + i] = res[i];
  if (status != 0) return status;
  for (k = 0; k < NH; ++k) {
    double *uk = w + k * su, *xk1 = w + k * su + NUS;
    for (i = 0; i < NUS; ++i) uk[i] += s->u[k][i];
    for (i = 0; i < NXS; ++i) xk1[i] += s->x[k + 1][i];
  }
  s->c.arg[0] = w; s->c.arg[1] = p; s->c.res[0] = &info[2];
  if (nmpc_rti_cost(s->c.arg, s->c.res, s->c.iw, s->c.w, 0)) return -2;
  info[10] = now_s() - t3;
  return 0;
}

/* Auxiliary-law data for nmpc_ric_prepare. law (66): -F^-1 S, F^-1, F^-1 S, F' (4 x 4 each,
   row-major), alpha1, alpha2; off_wind: offset of the wind (3) in p. */
void nmpc_ric_set_aux(ric_t *s, int off_wind, const double *law) {
  int i;
  for (i = 0; i < NUS * NUS; ++i) {
    s->nfs[i] = law[i]; s->fi[i] = law[16 + i]; s->fs[i] = law[32 + i]; s->ft[i] = law[48 + i];
  }
  s->al1 = law[64]; s->al2 = law[65]; s->off_wind = off_wind; s->has_aux = 1;
}

/* h, g, V without fused multiply-adds: the same roundings as the scalar Python of
   controller.step.auxiliary_terms (so the certified fallback is the same number) */
#if defined(__GNUC__) && !defined(__clang__)
#define NO_FMA __attribute__((optimize("fp-contract=off")))
#else
#define NO_FMA
#endif

/* (-pi, pi], as controller.frames.wrap_angle */
NO_FMA static double wrap_pi(double a) {
  double w = fmod(a + M_PI, 2.0 * M_PI);
  if (w < 0.0) w += 2.0 * M_PI;
  w -= M_PI;
  return w <= -M_PI ? M_PI : w;
}

NO_FMA static void mv4(const double *m, const double *v, double *out) {
  int i;
  for (i = 0; i < NUS; ++i)
    out[i] = m[4 * i] * v[0] + m[4 * i + 1] * v[1] + m[4 * i + 2] * v[2] + m[4 * i + 3] * v[3];
}

/* The per-step work before the solve, in the paper frame (ENU world, FLU body, SI units).
   in (15): x (8), wind ENU m/s (3, zeros = calm), eta_r_ddot at t (4); eta, eta_dot:
   (NH + 1) x 4 row-major, the reference and its derivative at t + delta k.
   Writes p[0:8] = x, the reference rows p[8 + 8 k : 16 + 8 k] = [eta_r, R(psi_r)' eta_r_dot]
   with the yaw moved to the measured branch (turns = round-half-even((psi - psi_r(t)) / 2 pi),
   as controller.nmpc), and p[off_wind : off_wind + 3] = wind; and
   out (12): h_w (4) (the wind-compensated auxiliary law, controller.step.auxiliary_terms),
   g = F' R(psi)' z2 (4), V, g' h_w, sum_i |g_i| u_max_i, 1 if some |h_w,i| > u_max_i else 0.
   Returns -1 without set_aux, 0 otherwise. */
NO_FMA int nmpc_ric_prepare(ric_t *s, const double *in, const double *eta, const double *eta_dot,
                     double *p, double *out) {
  const double *x = in, *wind = in + NXS, *dd = in + NXS + 3;
  double c, sn, z1[4], z2[4], mu[4], rmu[4], v[4], a[4], b[4], rz[4], w4[4], h[4], gg[4];
  double turns, k1, k2, gh = 0.0, box = 0.0, V, hsat = 0.0;
  int k, i;
  if (!s->has_aux) return -1;
  for (i = 0; i < NXS; ++i) p[i] = x[i];
  turns = 2.0 * M_PI * nearbyint((x[3] - eta[3]) / (2.0 * M_PI));
  for (k = 0; k <= NH; ++k) {
    const double *e = eta + 4 * k, *ed = eta_dot + 4 * k;
    double *xr = p + NXS + NXS * k;
    const double cr = cos(e[3]), sr = sin(e[3]);
    xr[0] = e[0]; xr[1] = e[1]; xr[2] = e[2]; xr[3] = e[3] + turns;
    xr[4] = cr * ed[0] + sr * ed[1];
    xr[5] = -sr * ed[0] + cr * ed[1];
    xr[6] = ed[2]; xr[7] = ed[3];
  }
  for (i = 0; i < 3; ++i) p[s->off_wind + i] = wind[i];
  c = cos(x[3]); sn = sin(x[3]);
  z1[0] = eta[0] - x[0]; z1[1] = eta[1] - x[1]; z1[2] = eta[2] - x[2];
  z1[3] = wrap_pi(eta[3] - x[3]);
  z2[0] = eta_dot[0] - (c * x[4] - sn * x[5]) + s->al1 * z1[0];
  z2[1] = eta_dot[1] - (sn * x[4] + c * x[5]) + s->al1 * z1[1];
  z2[2] = eta_dot[2] - x[6] + s->al1 * z1[2];
  z2[3] = eta_dot[3] - x[7] + s->al1 * z1[3];
  k2 = s->al1 + s->al2; k1 = 1.0 - s->al1 * s->al1;
  mu[0] = dd[0] - x[7] * (-sn * x[4] - c * x[5]) + k2 * z2[0] + k1 * z1[0];
  mu[1] = dd[1] - x[7] * (c * x[4] - sn * x[5]) + k2 * z2[1] + k1 * z1[1];
  mu[2] = dd[2] + k2 * z2[2] + k1 * z1[2];
  mu[3] = dd[3] + k2 * z2[3] + k1 * z1[3];
  rmu[0] = c * mu[0] + sn * mu[1]; rmu[1] = -sn * mu[0] + c * mu[1];
  rmu[2] = mu[2]; rmu[3] = mu[3];
  v[0] = x[4]; v[1] = x[5]; v[2] = x[6]; v[3] = x[7];
  mv4(s->nfs, v, a); mv4(s->fi, rmu, b);
  w4[0] = c * wind[0] + sn * wind[1]; w4[1] = -sn * wind[0] + c * wind[1];
  w4[2] = wind[2]; w4[3] = 0.0;
  mv4(s->fs, w4, rz);
  for (i = 0; i < NUS; ++i) h[i] = (a[i] + b[i]) + rz[i];
  rz[0] = c * z2[0] + sn * z2[1]; rz[1] = -sn * z2[0] + c * z2[1]; rz[2] = z2[2]; rz[3] = z2[3];
  mv4(s->ft, rz, gg);
  V = 0.5 * ((z1[0] * z1[0] + z1[1] * z1[1] + z1[2] * z1[2] + z1[3] * z1[3])
             + (z2[0] * z2[0] + z2[1] * z2[1] + z2[2] * z2[2] + z2[3] * z2[3]));
  for (i = 0; i < NUS; ++i) {
    out[i] = h[i]; out[4 + i] = gg[i];
    gh += gg[i] * h[i];
    box += fabs(gg[i]) * s->u_max[i];
    if (fabs(h[i]) > s->u_max[i]) hsat = 1.0;
  }
  out[8] = V; out[9] = gh; out[10] = box; out[11] = hsat;
  return 0;
}

/* The fallback checks' data on the solution w (12 NH) of a successful step, for the row the
   step imposed (g' u_0 >= rhs in p): chk (4) = [1 if every entry of w is finite else 0,
   max_{k,i} |u_k,i| - u_max_i, g' clip(u_0) - rhs (0 without the row), sum_i |g_i| u_max_i]. */
void nmpc_ric_checks(const ric_t *s, const double *w, const double *p, double *chk) {
  const int su = NUS + NXS;
  int i, k, finite = 1;
  double excess = -INFINITY, margin = 0.0, box = 0.0;
  for (i = 0; i < NH * su; ++i) if (!isfinite(w[i])) { finite = 0; break; }
  for (k = 0; k < NH; ++k)
    for (i = 0; i < NUS; ++i) {
      const double e = fabs(w[k * su + i]) - s->u_max[i];
      if (e > excess) excess = e; /* w is finite when this is read (the caller checks chk[0]) */
    }
  if (s->ng0) {
    const double *g = p + s->off_g;
    margin = -p[s->off_g + NUS];
    for (i = 0; i < NUS; ++i) {
      const double u = MIND(MAXD(w[i], -s->u_max[i]), s->u_max[i]);
      margin += g[i] * u;
      box += fabs(g[i]) * s->u_max[i];
    }
  }
  chk[0] = finite; chk[1] = excess; chk[2] = margin; chk[3] = box;
}

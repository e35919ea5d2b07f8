"""Native real-time iteration: CasADi-generated QP blocks + HPIPM called directly from C.

One call per step does everything in C (no Python between the pieces, no array conversion):

1. evaluate the generated ``nmpc_rti_data(w, p)`` (``Ocp.stage_arrays_function``): dynamics
   Jacobians, gaps, Gauss-Newton Hessians, gradients per stage;
2. load them into a persistent HPIPM OCP QP (nx = [0, 8, ..., 8], nu = [4, ..., 4, 0], input
   boxes only, one one-sided general constraint at stage 0 for (1d), no state bounds);
3. solve it with HPIPM's Riccati-based interior point method;
4. take the full step w <- w + dw and evaluate the cost J(w).

HPIPM and BLASFEO are the libraries shipped inside the CasADi wheel (headers in
``casadi/include``), so nothing has to be installed. The library is built and cached through
``controller.codegen_cache``; if that fails the caller uses ``controller.solvers.RtiBackend``'s
CasADi-conic path instead.

Only the wheel's copies can be bound: they are ``dlopen``ed by absolute path (RTLD_GLOBAL)
before the driver, whose DT_NEEDED entries then match them (the loader never searches
``LD_LIBRARY_PATH`` for a soname already loaded), and the driver carries DT_RPATH, not RUNPATH.
``check_identity`` then asks the loaded driver which files its HPIPM and BLASFEO symbols come
from (``dladdr``) and compares HPIPM's struct sizes (``*_strsize``) with the headers it was
compiled against; a mismatch raises RuntimeError (a foreign HPIPM with another struct layout
writes past the driver's memory).

Optional HPIPM settings (``NativeRti`` arguments): partial condensing of the N stages into
``cond_stages`` (0 = off), the Riccati variant ``ric_alg`` and the initial barrier ``mu0``.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

import casadi as ca

from controller import codegen_cache
from controller.model import NU, NX
from controller.ocp import Ocp
from controller.rti_driver import (
    DOUBLE_P,
    PROBLEM_ARGTYPES,
    WORK_HEADER,
    DriverHandle,
    doubles,
    load_driver,
    problem_args,
    rti_functions,
)

#: Bump when the C driver changes.
DRIVER_VERSION = 4

HPIPM_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}

_DRIVER_C = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include "nmpc_rti_casadi.c"
#include <stdlib.h>
#include "rti_work.h"
#include <string.h>
#include <math.h>
#include <time.h>
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_sol.h"
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_part_cond.h"

#define NXS 8
#define NUS 4

typedef struct {
  int N, ng0, off_g, nw, np;
  double u_max[NUS];
  struct d_ocp_qp_dim dim;
  struct d_ocp_qp qp;
  struct d_ocp_qp_sol sol;
  struct d_ocp_qp_ipm_arg arg;
  struct d_ocp_qp_ipm_ws ws;
  void *mem_dim, *mem_qp, *mem_sol, *mem_arg, *mem_ws;
  /* optional partial condensing into N2 < N stages (N2 = 0: off) */
  int N2, *block_size;
  struct d_ocp_qp_dim dim2;
  struct d_ocp_qp qp2;
  struct d_ocp_qp_sol sol2;
  struct d_part_cond_qp_arg carg;
  struct d_part_cond_qp_ws cws;
  void *mem_dim2, *mem_qp2, *mem_sol2, *mem_carg, *mem_cws;
  int *nx, *nu, *nbx, *nbu, *ng, *ns, *idxbu;
  /* generated-function work */
  rti_fn_work f, c; /* nmpc_rti_data, nmpc_rti_cost */
  /* QP blocks */
  double *A, *B, *b, *Q, *q, *r, *QN, *qN, J, *Rk, *lbu, *ubu, *du, *dx;
} rti_t;

/* Identity of the HPIPM/BLASFEO actually bound to this library: the files (dladdr of one
   symbol of each) and the struct sizes HPIPM was built with against the ones of the headers
   this driver was compiled with. Returns 0 if the sizes agree, else the number of mismatches. */
extern int blasfeo_memsize_dmat(int m, int n);
int nmpc_rti_identity(char *hpipm_file, char *blasfeo_file, int n) {
  Dl_info info;
  int bad = 0;
  hpipm_file[0] = blasfeo_file[0] = 0;
  if (dladdr((void *)&d_ocp_qp_ipm_solve, &info) && info.dli_fname)
    strncpy(hpipm_file, info.dli_fname, n - 1);
  if (dladdr((void *)&blasfeo_memsize_dmat, &info) && info.dli_fname)
    strncpy(blasfeo_file, info.dli_fname, n - 1);
  hpipm_file[n - 1] = blasfeo_file[n - 1] = 0;
  bad += d_ocp_qp_dim_strsize() != sizeof(struct d_ocp_qp_dim);
  bad += d_ocp_qp_strsize() != sizeof(struct d_ocp_qp);
  bad += d_ocp_qp_sol_strsize() != sizeof(struct d_ocp_qp_sol);
  bad += d_ocp_qp_ipm_arg_strsize() != sizeof(struct d_ocp_qp_ipm_arg);
  bad += d_ocp_qp_ipm_ws_strsize() != sizeof(struct d_ocp_qp_ipm_ws);
  return bad;
}

static double now_s(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

void nmpc_rti_free(rti_t *s) {
  if (!s) return;
  free(s->mem_dim); free(s->mem_qp); free(s->mem_sol); free(s->mem_arg); free(s->mem_ws);
  free(s->block_size); free(s->mem_dim2); free(s->mem_qp2); free(s->mem_sol2);
  free(s->mem_carg); free(s->mem_cws);
  free(s->nx); free(s->nu); free(s->nbx); free(s->nbu); free(s->ng); free(s->ns); free(s->idxbu);
  rti_fn_work_free(&s->f); rti_fn_work_free(&s->c);
  free(s->A); free(s->B); free(s->b); free(s->Q); free(s->q); free(s->r); free(s->QN);
  free(s->qN); free(s->Rk); free(s->lbu); free(s->ubu); free(s->du); free(s->dx);
  free(s);
}

/* R2: 2 delta diag(R) (4); opts: mode, iter_max; tol: stat, eq, ineq, comp; N2: partial
   condensing into N2 stages (0 or >= N: solve the stage-wise QP as it is); ric_alg: HPIPM's
   Riccati variant (0 classical, 1 square-root; < 0: the mode's default); mu0: initial barrier
   parameter (<= 0: the mode's default) */
rti_t *nmpc_rti_create(int N, int ng0, int off_g, const double *u_max, const double *R2,
                       int mode, int iter_max, const double *tol, int N2, int ric_alg,
                       double mu0) {
  struct d_ocp_qp_dim *sdim;
  rti_t *s = (rti_t *)xcalloc(sizeof(rti_t));
  int k, i;
  if (!s) return NULL;
  s->N = N; s->ng0 = ng0; s->off_g = off_g;
  for (i = 0; i < NUS; ++i) s->u_max[i] = u_max[i];
  s->nx = (int *)xcalloc((N + 1) * sizeof(int)); s->nu = (int *)xcalloc((N + 1) * sizeof(int));
  s->nbx = (int *)xcalloc((N + 1) * sizeof(int)); s->nbu = (int *)xcalloc((N + 1) * sizeof(int));
  s->ng = (int *)xcalloc((N + 1) * sizeof(int)); s->ns = (int *)xcalloc((N + 1) * sizeof(int));
  s->idxbu = (int *)xcalloc(NUS * sizeof(int));
  for (k = 0; k <= N; ++k) {
    s->nx[k] = k == 0 ? 0 : NXS;
    s->nu[k] = k < N ? NUS : 0;
    s->nbx[k] = 0;
    s->nbu[k] = k < N ? NUS : 0;
    s->ng[k] = k == 0 ? ng0 : 0;
    s->ns[k] = 0;
  }
  for (i = 0; i < NUS; ++i) s->idxbu[i] = i;
  s->mem_dim = xcalloc(d_ocp_qp_dim_memsize(N));
  d_ocp_qp_dim_create(N, &s->dim, s->mem_dim);
  d_ocp_qp_dim_set_all(s->nx, s->nu, s->nbx, s->nbu, s->ng, s->ns, &s->dim);
  s->mem_qp = xcalloc(d_ocp_qp_memsize(&s->dim));
  d_ocp_qp_create(&s->dim, &s->qp, s->mem_qp);
  s->mem_sol = xcalloc(d_ocp_qp_sol_memsize(&s->dim));
  d_ocp_qp_sol_create(&s->dim, &s->sol, s->mem_sol);
  sdim = &s->dim;
  s->N2 = (N2 > 0 && N2 < N) ? N2 : 0;
  if (s->N2) {
    s->block_size = (int *)xcalloc((s->N2 + 1) * sizeof(int));
    d_part_cond_qp_compute_block_size(N, s->N2, s->block_size);
    s->mem_dim2 = xcalloc(d_ocp_qp_dim_memsize(s->N2));
    d_ocp_qp_dim_create(s->N2, &s->dim2, s->mem_dim2);
    d_part_cond_qp_compute_dim(&s->dim, s->block_size, &s->dim2);
    s->mem_carg = xcalloc(d_part_cond_qp_arg_memsize(s->N2));
    d_part_cond_qp_arg_create(s->N2, &s->carg, s->mem_carg);
    d_part_cond_qp_arg_set_default(&s->carg);
    s->mem_cws = xcalloc(d_part_cond_qp_ws_memsize(&s->dim, s->block_size, &s->dim2, &s->carg));
    d_part_cond_qp_ws_create(&s->dim, s->block_size, &s->dim2, &s->carg, &s->cws, s->mem_cws);
    s->mem_qp2 = xcalloc(d_ocp_qp_memsize(&s->dim2));
    d_ocp_qp_create(&s->dim2, &s->qp2, s->mem_qp2);
    s->mem_sol2 = xcalloc(d_ocp_qp_sol_memsize(&s->dim2));
    d_ocp_qp_sol_create(&s->dim2, &s->sol2, s->mem_sol2);
    sdim = &s->dim2;
  }
  s->mem_arg = xcalloc(d_ocp_qp_ipm_arg_memsize(sdim));
  d_ocp_qp_ipm_arg_create(sdim, &s->arg, s->mem_arg);
  d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)mode, &s->arg);
  d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &s->arg);
  d_ocp_qp_ipm_arg_set_tol_stat((double *)&tol[0], &s->arg);
  d_ocp_qp_ipm_arg_set_tol_eq((double *)&tol[1], &s->arg);
  d_ocp_qp_ipm_arg_set_tol_ineq((double *)&tol[2], &s->arg);
  d_ocp_qp_ipm_arg_set_tol_comp((double *)&tol[3], &s->arg);
  if (ric_alg >= 0) d_ocp_qp_ipm_arg_set_ric_alg(&ric_alg, &s->arg);
  if (mu0 > 0) d_ocp_qp_ipm_arg_set_mu0(&mu0, &s->arg);
  s->mem_ws = xcalloc(d_ocp_qp_ipm_ws_memsize(sdim, &s->arg));
  d_ocp_qp_ipm_ws_create(sdim, &s->arg, &s->ws, s->mem_ws);

  if (rti_fn_work_alloc(&s->f, nmpc_rti_data_work)
      || rti_fn_work_alloc(&s->c, nmpc_rti_cost_work)) {
    nmpc_rti_free(s);
    return NULL;
  }

  s->A = (double *)xcalloc(NXS * NXS * N * sizeof(double));
  s->B = (double *)xcalloc(NXS * NUS * N * sizeof(double));
  s->b = (double *)xcalloc(NXS * N * sizeof(double));
  s->Q = (double *)xcalloc(NXS * NXS * N * sizeof(double));
  s->q = (double *)xcalloc(NXS * N * sizeof(double));
  s->r = (double *)xcalloc(NUS * N * sizeof(double));
  s->QN = (double *)xcalloc(NXS * NXS * sizeof(double));
  s->qN = (double *)xcalloc(NXS * sizeof(double));
  s->Rk = (double *)xcalloc(NUS * NUS * sizeof(double));
  s->lbu = (double *)xcalloc(NUS * sizeof(double));
  s->ubu = (double *)xcalloc(NUS * sizeof(double));
  s->du = (double *)xcalloc(NUS * sizeof(double));
  s->dx = (double *)xcalloc(NXS * sizeof(double));
  for (i = 0; i < NUS; ++i) s->Rk[i * NUS + i] = R2[i];
  d_ocp_qp_set_all_zero(&s->qp);
  for (k = 0; k < N; ++k) {
    d_ocp_qp_set_R(k, s->Rk, &s->qp);
    d_ocp_qp_set_idxbu(k, s->idxbu, &s->qp);
  }
  if (ng0 > 0) {
    double zero = 0.0;
    d_ocp_qp_set_ug_mask(0, &zero, &s->qp);  /* one-sided: g'u0 >= g'h only */
  }
  return s;
}

/* One RTI: w (in/out, 12N), p (in). info: [status, iterations, cost, res_stat, res_eq,
   res_ineq, res_comp, t_data, t_load, t_qp, t_cost] (times in s). Returns the HPIPM status
   (0 = success), -1 if the QP data are not finite, -2 if a generated function failed. */
int nmpc_rti_step(rti_t *s, double *w, const double *p, double *info) {
  int N = s->N, k, i, status = 0, iter = 0;
  double res[4], t0 = now_s(), t1, t2, t3;
  for (i = 0; i < 11; ++i) info[i] = 0.0;
  info[2] = NAN;
  const int su = NUS + NXS;
  s->f.arg[0] = w; s->f.arg[1] = p;
  s->f.res[0] = s->A; s->f.res[1] = s->B; s->f.res[2] = s->b; s->f.res[3] = s->Q;
  s->f.res[4] = s->q; s->f.res[5] = s->r; s->f.res[6] = s->QN; s->f.res[7] = s->qN;
  s->f.res[8] = &s->J;
  if (nmpc_rti_data(s->f.arg, s->f.res, s->f.iw, s->f.w, 0)) return -2;
  for (i = 0; i < NXS * N; ++i) if (!isfinite(s->b[i]) || !isfinite(s->q[i])) return -1;
  for (i = 0; i < NXS * NXS * N; ++i) if (!isfinite(s->A[i]) || !isfinite(s->Q[i])) return -1;
  t1 = now_s();
  info[7] = t1 - t0;
  for (k = 0; k < N; ++k) {
    const double *uk = w + k * su;
    if (k > 0) {
      d_ocp_qp_set_A(k, s->A + k * NXS * NXS, &s->qp);
      d_ocp_qp_set_Q(k, s->Q + k * NXS * NXS, &s->qp);
      d_ocp_qp_set_q(k, s->q + k * NXS, &s->qp);
    }
    d_ocp_qp_set_B(k, s->B + k * NXS * NUS, &s->qp);
    d_ocp_qp_set_b(k, s->b + k * NXS, &s->qp);
    d_ocp_qp_set_r(k, s->r + k * NUS, &s->qp);
    for (i = 0; i < NUS; ++i) {
      s->lbu[i] = -s->u_max[i] - uk[i];
      s->ubu[i] = s->u_max[i] - uk[i];
    }
    d_ocp_qp_set_lbu(k, s->lbu, &s->qp);
    d_ocp_qp_set_ubu(k, s->ubu, &s->qp);
  }
  d_ocp_qp_set_Q(N, s->QN, &s->qp);
  d_ocp_qp_set_q(N, s->qN, &s->qp);
  if (s->ng0 > 0) {
    const double *g = p + s->off_g;
    double lg = p[s->off_g + NUS], big = 1e10;
    for (i = 0; i < NUS; ++i) lg -= g[i] * w[i];
    d_ocp_qp_set_D(0, (double *)g, &s->qp);  /* 1 x 4, column-major = the vector g */
    d_ocp_qp_set_lg(0, &lg, &s->qp);
    d_ocp_qp_set_ug(0, &big, &s->qp);
  }
  t2 = now_s();
  info[8] = t2 - t1;
  if (s->N2) {
    d_part_cond_qp_cond(&s->qp, &s->qp2, &s->carg, &s->cws);
    d_ocp_qp_ipm_solve(&s->qp2, &s->sol2, &s->arg, &s->ws);
  } else {
    d_ocp_qp_ipm_solve(&s->qp, &s->sol, &s->arg, &s->ws);
  }
  t3 = now_s();
  info[9] = t3 - t2;
  d_ocp_qp_ipm_get_status(&s->ws, &status);
  d_ocp_qp_ipm_get_iter(&s->ws, &iter);
  d_ocp_qp_ipm_get_max_res_stat(&s->ws, &res[0]);
  d_ocp_qp_ipm_get_max_res_eq(&s->ws, &res[1]);
  d_ocp_qp_ipm_get_max_res_ineq(&s->ws, &res[2]);
  d_ocp_qp_ipm_get_max_res_comp(&s->ws, &res[3]);
  info[0] = status; info[1] = iter;
  for (i = 0; i < 4; ++i) info[3 + i] = res[i];
  if (status != 0) return status;
  if (s->N2) d_part_cond_qp_expand_sol(&s->qp, &s->sol2, &s->sol, &s->carg, &s->cws);
  for (k = 0; k < N; ++k) {
    double *uk = w + k * su, *xk1 = w + k * su + NUS;
    d_ocp_qp_sol_get_u(k, &s->sol, s->du);
    d_ocp_qp_sol_get_x(k + 1, &s->sol, s->dx);
    for (i = 0; i < NUS; ++i) uk[i] += s->du[i];
    for (i = 0; i < NXS; ++i) xk1[i] += s->dx[i];
  }
  s->c.arg[0] = w; s->c.arg[1] = p; s->c.res[0] = &info[2];
  if (nmpc_rti_cost(s->c.arg, s->c.res, s->c.iw, s->c.w, 0)) return -2;
  info[10] = now_s() - t3;
  return 0;
}
"""


def hpipm_available() -> bool:
    """True if the CasADi wheel ships HPIPM's headers and libraries."""
    return codegen_cache.casadi_hpipm_paths() is not None


def check_identity(lib: ctypes.CDLL, intended: tuple[Path, Path]) -> tuple[str, str]:
    """The (HPIPM, BLASFEO) files the loaded driver is bound to, checked against the intended
    ones (the CasADi wheel's) and against the struct sizes of the headers it was compiled with.
    RuntimeError naming the foreign file if another copy got bound (e.g. from LD_LIBRARY_PATH:
    a build with another struct layout writes past our memory)."""
    n = 4096
    hp, bf = ctypes.create_string_buffer(n), ctypes.create_string_buffer(n)
    lib.nmpc_rti_identity.restype = ctypes.c_int
    lib.nmpc_rti_identity.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_int]
    bad = int(lib.nmpc_rti_identity(hp, bf, n))
    got = (hp.value.decode(errors="replace"), bf.value.decode(errors="replace"))
    for what, file, want in zip(("HPIPM", "BLASFEO"), got, intended, strict=True):
        if not file or os.path.realpath(file) != os.path.realpath(want):
            raise RuntimeError(
                f"the RTI driver is bound to {what} {file or '(unknown file)'}, not {want}"
            )
    if bad:
        raise RuntimeError(
            f"HPIPM {got[0]} disagrees with its headers on {bad} struct size(s)"
        )
    return got


class NativeRti(DriverHandle):
    """ctypes handle on the compiled driver. ``step(w, p)`` updates w in place."""

    def __init__(self, ocp: Ocp, hessian_mode: str, hpipm_mode: str, iter_max: int,
                 tol: tuple[float, float, float, float], cond_stages: int = 0,
                 ric_alg: int = -1, mu0: float = 0.0) -> None:
        assert NX == 8 and NU == 4  # the driver is written for the paper's model sizes
        spec = ocp.spec
        data_fn, cost_fn, graph_hash = rti_functions(ocp, hessian_mode)
        self.cache_key = codegen_cache.structure_key(
            "rti-native", DRIVER_VERSION, _DRIVER_C, WORK_HEADER, spec, hessian_mode,
            ca.__version__, codegen_cache.CFLAGS, graph_hash,
        )
        paths = codegen_cache.casadi_hpipm_paths()
        if paths is None:
            raise RuntimeError("this CasADi build ships no HPIPM headers/libraries")
        include_dir, lib_dir = paths
        files = codegen_cache.casadi_hpipm_files()
        if files is None:
            raise RuntimeError("this CasADi build ships no BLASFEO library next to HPIPM")
        # bind HPIPM/BLASFEO to the wheel's copies by absolute path before the driver loads
        # (its DT_NEEDED entries then match these objects; LD_LIBRARY_PATH is never searched)
        self._pinned = codegen_cache.preload_by_path([files[1], files[0]])
        lib = load_driver(
            "native RTI driver", self.cache_key, [data_fn, cost_fn],
            {"nmpc_rti_driver.c": _DRIVER_C},
            include_dirs=[include_dir], lib_dirs=[lib_dir], libs=["hpipm", "blasfeo", "dl"],
            ldflags=["-Wl,-Bsymbolic"],  # bind the driver's calls inside this library
        )
        self.hpipm_file, self.blasfeo_file = check_identity(lib, files)
        super().__init__(
            lib, "nmpc_rti",
            [*PROBLEM_ARGTYPES, ctypes.c_int, ctypes.c_int, DOUBLE_P, ctypes.c_int, ctypes.c_int,
             ctypes.c_double],
            [*problem_args(ocp), HPIPM_MODES[hpipm_mode], int(iter_max), doubles(tol),
             int(cond_stages), int(ric_alg), float(mu0)],
            spec.nw, spec.np_, "HPIPM",
        )

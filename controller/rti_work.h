/* The CasADi work arrays of a generated function, shared by the compiled RTI drivers
   (controller/rti_native.py, controller/rti_riccati.c; controller/rti_driver.py builds both).

   Include after the generated "nmpc_rti_casadi.c" (casadi_real, casadi_int) and <stdlib.h>.
   rti_fn_work_alloc sizes the arrays with the function's generated *_work call; every array
   has at least one byte, so a zero size is not mistaken for a failed allocation. */
#ifndef NMPC_RTI_WORK_H
#define NMPC_RTI_WORK_H

typedef struct {
  const casadi_real **arg; casadi_real **res; casadi_int *iw; casadi_real *w;
} rti_fn_work;

typedef int (*rti_work_sizes)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw,
                              casadi_int *sz_w);

/* calloc of n bytes, at least one */
static void *xcalloc(size_t n) { return calloc(1, n > 0 ? n : 1); }

/* Allocate fw's arrays for the function whose sizes `sizes` reports; 0 on success, -1 if an
   allocation failed (free with rti_fn_work_free either way). */
static int rti_fn_work_alloc(rti_fn_work *fw, rti_work_sizes sizes) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  sizes(&sz_arg, &sz_res, &sz_iw, &sz_w);
  fw->arg = (const casadi_real **)xcalloc(sz_arg * sizeof(casadi_real *));
  fw->res = (casadi_real **)xcalloc(sz_res * sizeof(casadi_real *));
  fw->iw = (casadi_int *)xcalloc(sz_iw * sizeof(casadi_int));
  fw->w = (casadi_real *)xcalloc(sz_w * sizeof(casadi_real));
  return fw->arg && fw->res && fw->iw && fw->w ? 0 : -1;
}

static void rti_fn_work_free(rti_fn_work *fw) {
  free(fw->arg); free(fw->res); free(fw->iw); free(fw->w);
}

#endif

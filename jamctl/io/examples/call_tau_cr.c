/* Minimal C caller of jamctl's exported code: tau_cr(A, s, sigma_n, params) (Eq. 7).
 * Build: cc call_tau_cr.c jamctl_model.c -lm -o call_tau_cr   (files from `jamctl export`)
 */
#include <stdio.h>
#include "jamctl_model.h"

int main(void) {
  /* isotropic-like orientation, traction in +x, sigma_n = 1000 Pa, rg = 0.6, mu_s = 0.38,
     normal_stress_coupling = 1, then the Eq. (5) shape vector (manifest.json, "shape"): the
     printed constants lambda_k, psi_c, psi_k, eta_c, eta_k, no factor given directly
     (w = 0, v = 0 for lambda, psi, eta) and rate_scale 1 */
  const casadi_real A[9] = {0.7, 0.11, 0.0, 0.11, 0.12, 0.0, 0.0, 0.0, 0.18};
  const casadi_real s = 1.0, sigma_n = 1000.0;
  const casadi_real params[15] = {0.6, 0.38, 1.0, 5.5, 0.85, 4.0, 0.746, 4.266,
                                  0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0};
  casadi_real tau = 0.0;
  const casadi_real *arg[4] = {A, &s, &sigma_n, params};
  casadi_real *res[1] = {&tau};
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  tau_cr_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int iw[64];
  casadi_real w[256];
  if (sz_iw > 64 || sz_w > 256) return 2;
  if (tau_cr(arg, res, iw, w, 0)) return 1;
  printf("%.17g\n", tau);
  return 0;
}

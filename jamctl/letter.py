"""The Letter this project implements, and the numbers it states (for comparisons only: nothing
in jamctl is tuned to them).

M. Amereh and B. Nadler, "Orientational-induced strain hardening of axisymmetric grains", a Letter
from the Department of Mechanical Engineering, University of Victoria, British Columbia, Canada.
"""

#: The Letter's stated numbers (r_g = 0.6 unless said otherwise).
LETTER = {
    "tau_cr_max_ratio": 1.19,
    "tau_cr_min_ratio": 0.98,
    "gamma_cr_1.1": 0.62,
    "gamma_cr_1.13": 0.83,
    "rg_most_hardening": 0.6,
    "least_hardening": 0.06,
    # Fig. 4 (its text): jamming "at t_hat ~ 400" for 1.1 (1.13 "very similar with respect to
    # time"), at gamma = 0.59 and 0.81, "approaching" gamma_cr = 0.62 and 0.83
    "t_jam_1.1": 400.0,
    "gamma_jam_1.1": 0.59,
    "gamma_jam_1.13": 0.81,
}

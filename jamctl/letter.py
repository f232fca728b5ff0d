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
}

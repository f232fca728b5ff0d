"""The independent NumPy/SciPy model (:mod:`jamctl.bench.scripts.scipy_model`), for jamctl's
baselines and checks. It lives beside the peer scripts so that they run standalone (NumPy and
SciPy only, no jamctl import), as a user's script would."""

from jamctl.bench.scripts.scipy_model import (  # noqa: F401
    PRINTED,
    LayerODE,
    critical_shear,
    held_run,
    reversal_curves,
    shape_functions,
    steady_state,
    strain_rate,
)

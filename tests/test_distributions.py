"""The t quantile and chi-square survival function of a fit's statistics
(``jamctl.solvers.distributions``, standard library only) against SciPy's, and a whole
calibration that does not import ``scipy.special``."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.special import chdtrc, stdtr, stdtrit

from jamctl.solvers import distributions as D

DOFS = [1, 2, 2.5, 3, 4, 7, 10, 30, 100, 1597, 9999, 1e4, 1e5, 1e6]


@pytest.mark.parametrize("dof", DOFS)
def test_t_quantile_agrees_with_scipy(dof):
    for p in (0.6, 0.9, 0.95, 0.975, 0.995, 0.9995, 1 - 1e-8, 0.025):
        assert D.t_quantile(dof, p) == pytest.approx(float(stdtrit(dof, p)), rel=1e-10)


@pytest.mark.parametrize("dof", DOFS)
def test_t_quantile_inverts_the_tail(dof):
    """Near the median SciPy's own quantile is the less exact (its tail differs from the asked
    1 - p by 4e-11 at dof = 4): check the round trip through SciPy's tail instead."""
    for p in (0.5000001, 0.51, 0.7, 0.975):
        t = D.t_quantile(dof, p)
        assert float(stdtr(dof, -t)) == pytest.approx(1 - p, rel=1e-9)
        assert D.t_quantile(dof, 1 - p) == -t


@pytest.mark.parametrize("dof", [1.5, 3, 30, 1597, 1e5])
def test_t_tail_agrees_with_scipy_far_out(dof):
    for t in (1e-8, 0.1, 1.0, 2.0, 5.0, 30.0):
        assert D.t_tail(dof, t) == pytest.approx(float(stdtr(dof, -t)), rel=1e-9)


@pytest.mark.parametrize("dof", [1, 2, 3, 5, 10, 50, 197, 1597, 1e4, 1e5])
def test_chi2_survival_agrees_with_scipy(dof):
    for x in [0.001, 50.0, *(dof * np.array([0.01, 0.3, 0.8, 0.99, 1, 1.01, 1.2, 2, 5]))]:
        ref = float(chdtrc(dof, x))
        assert D.chi2_survival(dof, x) == pytest.approx(ref, rel=1e-9, abs=1e-300)
    assert D.chi2_survival(dof, 0.0) == 1.0


def test_bad_arguments_raise():
    for dof, p in ((0, 0.5), (3, 0.0), (3, 1.0)):
        with pytest.raises(ValueError):
            D.t_quantile(dof, p)


def test_a_calibration_does_not_import_scipy_special(tmp_path):
    """``scipy.special`` costs ~0.35 s to import: a fit's statistics do without it."""
    code = (
        "import sys, numpy as np\n"
        "from jamctl.solvers import calibration as cal\n"
        "g = np.linspace(0.2, 4, 30)\n"
        "s = cal.Series('c', 0.5, 'tau_cr_ratio', g, 1 + 0.1 * g, np.full(30, 1e-2))\n"
        "q0 = np.r_[0.0, 0.38, 0.0, cal.model.DEFAULT_SHAPE]\n"
        "p = cal.Problem(('psi_c',), np.array([0.1]), np.array([2.0]), np.array([0.85]), q0,"
        " [s])\n"
        "f = cal.levenberg_marquardt(p, p.start)\n"
        "st = cal.statistics(p, f)\n"
        "print(st['parameters']['psi_c']['ci95'] is not None, 'scipy.special' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False"]

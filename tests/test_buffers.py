"""jamctl.buffers: CasADi calls on NumPy memory give what plain calls give."""

import sys
import threading

import casadi as ca
import numpy as np
import pytest

from jamctl import buffers


def _plain(fn, *args):
    out = fn(*args)
    return [np.array(o) for o in (out if isinstance(out, (list, tuple)) else [out])]


def test_dense_sparse_and_broadcast_inputs_and_outputs_match_a_plain_call():
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y")
    jac = ca.jacobian(ca.vertcat(x[0] * x[1], x[2] ** 2, x[0] * y), x)  # 3x3, 4 nonzeros
    fn = ca.Function("f", [x, y], [jac, ca.sin(x) * y], ["x", "y"], ["jac", "s"])
    assert not fn.sparsity_out(0).is_dense()
    a = np.array([0.3, -1.2, 2.5])
    for got, want in zip(buffers.call(fn, a, 1.7), _plain(fn, a, 1.7)):
        np.testing.assert_array_equal(got, want)
    # by name; an input not given is 0
    np.testing.assert_array_equal(buffers.call(fn, x=a)[1], np.zeros((3, 1)))
    # a map: a column repeated over the columns, a scalar repeated, an input shared by all
    m = fn.map("m", "serial", 4, [1], [])
    X = np.arange(12.0).reshape(3, 4)
    for got, want in zip(buffers.call(m, X, 0.5), _plain(m, X, 0.5)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(
        buffers.call(m, a, 0.5)[1], _plain(m, np.tile(a[:, None], 4), 0.5)[1]
    )
    # a sparse input takes the values at its nonzeros
    d = ca.SX.sym("d", ca.Sparsity.diag(3))
    g = ca.Function("g", [d], [ca.sum1(d).T])
    M = np.arange(9.0).reshape(3, 3)
    np.testing.assert_array_equal(buffers.call(g, M)[0], _plain(g, ca.DM(M))[0])


def test_a_wrong_shape_is_an_error_and_solver_failures_raise():
    x = ca.SX.sym("x", 3)
    fn = ca.Function("f", [x], [2 * x])
    with pytest.raises(ValueError, match=r"input i0: an array of shape \(2,\)"):
        buffers.call(fn, np.ones(2))
    s, z = ca.SX.sym("s"), ca.SX.sym("z")
    idas = ca.integrator(
        "F", "idas", {"x": s, "z": z, "ode": -100 * s, "alg": z - s}, 0, 1.0,
        {"max_num_steps": 3, "calc_ic": False, "disable_internal_warnings": True},
    )  # fmt: skip
    with pytest.raises(RuntimeError, match="IDA_TOO_MUCH_WORK"):
        buffers.call(idas, x0=1.0, z0=1.0)


def test_each_thread_has_its_own_buffer():
    x = ca.SX.sym("x", 200)
    fn = ca.Function("f", [x], [ca.cumsum(x) * 2])
    inputs = [np.random.default_rng(k).random(200) for k in range(4)]
    wrong = [0] * 4

    def work(k):
        want = 2 * np.cumsum(inputs[k])
        for _ in range(1000):
            wrong[k] += not np.array_equal(buffers.call(fn, inputs[k])[0].ravel(), want)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # threads switch inside calls (a shared buffer fails here)
    try:
        threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
    assert wrong == [0] * 4

"""SE(2) algebra: group axioms, inverse, exp/log, batch shapes, eq. (6) against finite differences."""

import numpy as np
import pytest
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tfservo.laws import se2

finite = st.floats(-5, 5, allow_nan=False)
elements = arrays(float, 3, elements=finite)
small = arrays(float, 3, elements=st.floats(-1e-7, 1e-7, allow_nan=False))


def same_element(g1, g2, tol="tight"):
    d = se2.compose(se2.inverse(g1), g2)
    assert_close(se2.norm(d), 0.0, tol)


@given(elements, elements, elements)
def test_associativity(a, b, c):
    same_element(se2.compose(se2.compose(a, b), c), se2.compose(a, se2.compose(b, c)))


@given(elements)
def test_identity_and_inverse(g):
    same_element(se2.compose(g, se2.IDENTITY), g, "exact")
    same_element(se2.compose(se2.IDENTITY, g), g, "exact")
    assert_close(se2.norm(se2.compose(g, se2.inverse(g))), 0, "tight")
    assert_close(se2.norm(se2.compose(se2.inverse(g), g)), 0, "tight")


@given(arrays(float, 3, elements=st.floats(-3, 3)).filter(lambda v: abs(v[2]) < 3.1))
def test_exp_log_round_trip(xi):
    assert_close(se2.log(se2.exp(xi)), xi, 1e-9)


@given(small)
def test_exp_log_near_identity(xi):
    assert_close(se2.log(se2.exp(xi)), xi, 1e-15)
    # series branch agrees with first order: exp(xi) ~ xi
    assert_close(se2.exp(xi), xi, 1e-13)


def test_exp_is_constant_velocity_arc():
    """exp(t c) integrates g_dot = X(g) c from the identity (ODE check with RK4)."""
    c = np.array([0.7, -0.2, 1.3])
    g, n, T = np.zeros(3), 2000, 1.7
    h = T / n
    f = lambda g: se2.X(g) @ c  # noqa: E731
    for _ in range(n):
        k1 = f(g)
        k2 = f(g + h / 2 * k1)
        k3 = f(g + h / 2 * k2)
        k4 = f(g + h * k3)
        g = g + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert_close(se2.exp(T * c), g, 1e-10)


@pytest.mark.parametrize("shape", [(), (4,), (2, 5)])
def test_batch_shapes(shape, rng):
    a = rng.normal(size=shape + (3,))
    b = rng.normal(size=shape + (3,))
    assert se2.compose(a, b).shape == shape + (3,)
    assert se2.norm(a).shape == shape
    assert se2.X(a).shape == shape + (3, 3)
    assert se2.Ad(a).shape == shape + (3, 3)
    flat = se2.compose(a.reshape(-1, 3), b.reshape(-1, 3)).reshape(shape + (3,))
    assert_close(se2.compose(a, b), flat, "exact")
    for i in np.ndindex(shape):
        assert_close(se2.compose(a[i], b[i]), se2.compose(a, b)[i], "exact")


def test_norm_wraps_angle():
    assert_close(se2.norm([0, 0, 2 * np.pi + 0.1]), 0.1, "tight")
    assert_close(se2.wrap_angle(np.pi), np.pi, "exact")
    assert_close(se2.wrap_angle(-np.pi), np.pi, "exact")  # (-pi, pi]
    assert_close(se2.norm([3.0, 4.0, 0.0]), 5.0, "exact")


def test_worked_example():
    """Hand-computed: (1, 0, pi/2) (1, 0, 0) = (1, 1, pi/2) and (1, 0, pi/2)^-1 = (0, 1, -pi/2)."""
    assert_close(se2.compose([1, 0, np.pi / 2], [1, 0, 0]), [1, 1, np.pi / 2], "tight")
    assert_close(se2.inverse([1, 0, np.pi / 2]), [0, 1, -np.pi / 2], "tight")


@given(elements, elements)
@settings(max_examples=50)
def test_adjoint_maps_body_velocities(g, c):
    """d/dt g exp(t c) g^-1 at 0 is the body velocity Ad(g) c (eq. 7 convention)."""
    h = 1e-6
    num = (
        se2.compose(se2.compose(g, se2.exp(h * c)), se2.inverse(g))
        - se2.compose(se2.compose(g, se2.exp(-h * c)), se2.inverse(g))
    ) / (2 * h)
    assert_close(num, se2.Ad(g) @ c, 1e-5 * (1 + np.abs(g).max() * np.abs(c).max()))


@given(elements, arrays(float, 2, elements=finite), arrays(float, 3, elements=finite))
@settings(max_examples=50)
def test_eq6_against_composed_motion(g_rm, v, c_r):
    """eq. (6): the derivative of g = g_or^-1 g_om with g_om moving by C v and g_or by c_r."""
    g_or = np.array([0.3, -1.0, 0.4])
    g_om = se2.compose(g_or, g_rm)
    h = 1e-6

    def g_at(t):
        return se2.between(se2.compose(g_or, se2.exp(t * c_r)), se2.compose(g_om, se2.exp(t * se2.C @ v)))

    num = (g_at(h) - g_at(-h)) / (2 * h)
    scale = 1 + np.abs(g_rm).max() * (np.abs(v).max() + np.abs(c_r).max())
    assert_close(num, se2.tracking_error_rate(g_rm, v, c_r), 1e-5 * scale)
    # and the unicycle model (3)-(4) is the special case c_r = 0 with g_or = identity
    assert_close(se2.unicycle_rate(g_om, v), se2.X(g_om) @ (se2.C @ v), "exact")


@pytest.mark.parametrize("w", [0.0, 1e-14, 1e-9, 3e-7, 1e-6, 2e-6, 1e-4, 0.1, 1.0, 3.0, -2.5])
def test_exp_against_the_matrix_exponential(w):
    """exp(xi) equals expm of the se(2) matrix [[0, -w, vx], [w, 0, vy], [0, 0, 0]], across the small angles
    where (1 - cos w) / w cancels (the formula has no series branch to get wrong)."""
    from scipy.linalg import expm

    vx, vy = 0.7, -0.4
    M = expm(np.array([[0.0, -w, vx], [w, 0.0, vy], [0.0, 0.0, 0.0]]))
    g = se2.exp(np.array([vx, vy, w]))
    assert_close(g[:2], M[:2, 2], 1e-15)
    assert_close(g[2], w, "exact")
    assert_close(se2.log(g), [vx, vy, w], 1e-14)


def test_module_constants_are_read_only():
    for a in (se2.C, se2.IDENTITY):
        with pytest.raises(ValueError):
            a[0] = 1.0

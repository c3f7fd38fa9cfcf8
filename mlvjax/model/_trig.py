"""sin and cos in plain jnp arithmetic: one argument reduction gives both.

XLA's float64 ``jnp.sin`` and ``jnp.cos`` cost about 6-7 ns an element on a CPU core; the
vector fields evaluate several per step. ``sincos`` reduces x by pi/2 (Cody-Waite, fdlibm's
three-part constant: n pi/2 is exact for |n| < 2^20) and evaluates fdlibm's degree-13 sin
and degree-12 cos kernels on [-pi/4, pi/4], choosing the quadrant by ``jnp.where``: a few
fused multiply-adds, vectorised by XLA.

Accuracy (tested against numpy in ulps): within 2 ulp for |x| <= 2^20 pi/2 (about 1.6e6).
Beyond that n pi/2 is rounded, and the error is bounded by ulp(x), the precision of x itself
(absolute 1.5e-8 at x = 1e8); callers keep their arguments small: the Fourier rotor reduces
time by its period first, and the model's angles stay within a few turns.
"""

import jax
import jax.numpy as jnp

from .._hold import hold

# fdlibm's e_rem_pio2.c: pi/2 = PIO2_1 + PIO2_2 + PIO2_3 + ..., each of 33 bits
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
# fdlibm's k_sin.c and k_cos.c minimax coefficients on [-pi/4, pi/4]
_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)

VALID_RANGE = 2.0**20 * 1.5707963267948966  # |x| below this: within 2 ulp


def _kernels(r):
    """(sin r, cos r) for |r| <= pi/4 (fdlibm __kernel_sin, __kernel_cos with no tail)."""
    z = r * r
    s = _S[1] + z * (_S[2] + z * (_S[3] + z * (_S[4] + z * _S[5])))
    sin = r + z * r * (_S[0] + z * s)
    c = z * (_C[0] + z * (_C[1] + z * (_C[2] + z * (_C[3] + z * (_C[4] + z * _C[5])))))
    hz = 0.5 * z
    w = 1.0 - hz
    cos = w + (((1.0 - w) - hz) + z * c)
    return sin, cos


@jax.custom_jvp
@jax.jit
def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(sin x, cos x), elementwise, for float64 x (see the module doc for the accuracy)."""
    x = jnp.asarray(x, dtype=jnp.float64)
    n = jnp.round(x * _TWO_OVER_PI)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    s, c = _kernels(r)
    # quadrant: x = n pi/2 + r; n - 4 floor(n / 4) is exact for integer n (jnp.mod is
    # XLA's fmod, which its CPU runtime calls element by element, unfused)
    q = n - 4.0 * jnp.floor(n * 0.25)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


@sincos.defjvp
@jax.jit
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    # held: the variational equations' Jacobian-vector products (TangentForm) each read s
    # and c, which XLA's CPU runtime would otherwise recompute inside every kernel that
    # consumes them (4.6x the sincos of a 4-tangent solve; held, it runs about a fifth
    # faster and its program is a third smaller)
    s, c = hold(*sincos(x))
    return (s, c), (c * dx, -s * dx)


def sin(x: jax.Array) -> jax.Array:
    """sin x by ``sincos``."""
    return sincos(x)[0]


def cos(x: jax.Array) -> jax.Array:
    """cos x by ``sincos``."""
    return sincos(x)[1]

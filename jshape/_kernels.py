"""The shared numerical kernels (layer 2, internal): poles, phi1, eq. 2.6 and the band scan.

Everything that evaluates residual vibration or searches a frequency band goes
through this module, so there is one copy of each kernel to trust, test and
compile: the public functions of :mod:`jshape.vibration` and
:mod:`jshape.insensitivity`, the design wing (constraints, fronts, command
layouts) and the CLI all call it.  (NumPy copies exist only where an
independent re-evaluation is the point: the certificate proofs of
:mod:`jshape.design.certificates` and the tests.)

The band scan's options travel in one hashable :class:`BandSpec` (a static
argument of the jitted kernels), so callers never pass nine positional
arguments and every caller with the same options shares one compiled kernel.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np

from . import _exported
from . import validation as _v
from .types import Shaper

#: Insensitivity kinds (module doc of :mod:`jshape.insensitivity`).
KINDS = ("contiguous", "symmetric", "total")
_BISECTIONS = 60
_SERIES = 1e-4


# ----------------------------------------------------------------------------- poles and transforms
def pole(omega, zeta=0.0, xp=jnp):
    """The mode's pole lam = zeta*omega + i*omega*sqrt(1-zeta^2) (eq. 2.5.a, 2.7); ``xp=np`` on the host."""
    if xp is np:
        omega, zeta = np.asarray(omega, dtype=float), np.asarray(zeta, dtype=float)
        return zeta * omega + 1j * (omega * np.sqrt(1.0 - zeta**2))
    omega = jnp.asarray(omega, dtype=float)
    zeta = jnp.asarray(zeta, dtype=float)
    return jax.lax.complex(zeta * omega, omega * jnp.sqrt(1.0 - zeta**2))


def phi1(z):
    """(exp(z) - 1)/z for complex z, accurate to a few ulp everywhere (docs/decisions.md D8).

    Uses expm1(x + iy) = expm1(x) cos y - 2 sin^2(y/2) + i e^x sin y, which has
    no cancellation, and the series 1 + z/2 + z^2/6 + z^3/24 for |z| < 1e-4
    (truncation < 1e-18; it also gives the right derivative 1/2 at z = 0).
    """
    z = jnp.asarray(z)
    small = jnp.abs(z) < _SERIES
    zs = jnp.where(small, jnp.ones_like(z), z)
    xs, ys = jnp.real(zs), jnp.imag(zs)
    em1 = jax.lax.complex(jnp.expm1(xs) * jnp.cos(ys) - 2.0 * jnp.sin(0.5 * ys) ** 2, jnp.exp(xs) * jnp.sin(ys))
    series = 1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))
    return jnp.where(small, series, em1 / zs)


# sin and cos on [-pi/4, pi/4] (Cephes' double-precision minimax coefficients, highest order first) and
# pi/2 in three parts of 33, 33 and 53 bits (fdlibm), so k * part is exact for |k| < 2**20.
_SIN = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
        -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
        2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)
_PIO2 = (1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624871116645580e-21)
SINCOS_MAX = 1e6  # |x| up to which :func:`sincos` is accurate to ~1 ulp


def _horner(coefs, x):
    y = coefs[0]
    for c in coefs[1:]:
        y = y * x + c
    return y


@jax.custom_jvp
def _sincos(x):
    """(sin x, cos x) of real ``x`` from plain arithmetic, so XLA fuses and vectorises it (D58).

    XLA's CPU ``sin``/``cos`` (and so complex ``exp``) cost ~12 ns per float64 element on this machine, a
    Cody-Waite reduction by pi/2 and two degree-13/14 polynomials ~3.5 ns.  Accurate to ~1 ulp for
    ``|x| <= SINCOS_MAX``; beyond it the error grows like a few ulp of x, the conditioning of the phase itself
    (tests/test_fast_kernels.py compares both ranges with NumPy).  The derivative is the exact pair
    (cos x, -sin x), not the polynomials' own.  Used as :func:`sincos`, its jitted form: a trace meets it as
    one call, traced once per shape (inlined, its ~40 operations per use made the band scans' first call 0.6 s
    slower, D59).
    """
    k = jnp.round(x * (2.0 / np.pi))
    r = ((x - k * _PIO2[0]) - k * _PIO2[1]) - k * _PIO2[2]
    r2 = r * r
    s = r + r * r2 * _horner(_SIN, r2)
    c = 1.0 - 0.5 * r2 + r2 * r2 * _horner(_COS, r2)
    q = jnp.mod(k, 4.0)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos(x)
    return (s, c), (c * dx, -s * dx)


sincos = jax.jit(_sincos)


def cexp(z):
    """exp(z) of complex ``z`` as exp(Re z) (cos + i sin)(Im z) with :func:`sincos` (|Im z| <= SINCOS_MAX)."""
    s, c = sincos(jnp.imag(z))
    e = jnp.exp(jnp.real(z))
    return jax.lax.complex(e * c, e * s)


def reciprocal(z):
    """1 / z of complex ``z`` by one real division (XLA's complex division is the general, slower one)."""
    x, y = jnp.real(z), jnp.imag(z)
    m = 1.0 / (x * x + y * y)
    return jax.lax.complex(x * m, -y * m)


def sum_last(terms):
    """Sum over the last axis of ``terms`` as a matrix-vector product with ones (D71).

    XLA's CPU backend fuses an elementwise producer into the reduction that consumes it and emits that fusion
    as a scalar loop: a segment transform's [poles, segments] terms summed by ``jnp.sum(..., axis=-1)`` ran
    3x slower than the same terms contracted by a dot, which keeps the producer a vectorised loop fusion
    (64 x 4096 M-CPRVPR4 surface 50 -> 16 ms).  Same sum up to the order of additions.
    """
    return jnp.matmul(terms, jnp.ones(terms.shape[-1], terms.dtype))


def phi1_shared(x, *ys):
    """(phi1(x + i y) for y in ``ys``): :func:`phi1`'s formula for arguments that share their real part.

    expm1(x + iy) = expm1(x) (1 - 2 s^2) - 2 s^2 + 2i e^x s c with (s, c) = :func:`sincos` (y/2): one real
    exponential pair for all of them and no XLA ``sin``/``cos`` (D59: a segment's phi1 terms, lam d and
    (lam +- iR) d, share Re(lam) d; the segment transforms become 2.5-3.5x faster); the series below |z| = 1e-4 as
    in :func:`phi1`.  Same accuracy as :func:`phi1`, input by input (tests/test_fast_kernels.py, against extended
    precision); for |y| beyond :data:`SINCOS_MAX` the error grows like a few ulp of y, the conditioning of the
    phase itself.
    """
    ex, em = jnp.exp(x), jnp.expm1(x)
    return tuple(_phi1_from(x, ex, em, y) for y in ys)


@jax.jit  # one call per use in a trace, traced once per shape (see sincos)
def _phi1_from(x, ex, em, y):
    """phi1(x + iy) from exp(x) = ``ex`` and expm1(x) = ``em`` (:func:`phi1_shared`)."""
    s, c = sincos(0.5 * y)
    s2 = s * s
    z = jax.lax.complex(x, y)
    small = x * x + y * y < _SERIES**2
    em1 = jax.lax.complex(em * (1.0 - 2.0 * s2) - 2.0 * s2, ex * (2.0 * s * c))
    series = 1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))
    return jnp.where(small, series, em1 * reciprocal(jnp.where(small, jnp.ones_like(z), z)))


def vibration_at_pole(x, lam, xp=jnp):
    """Eq. 2.6 at the pole ``lam``: exp(-Re(lam) tau) |P(lam)| / |distance| for any move ``x``.

    For an impulse shaper the decay factor goes inside the sum,
    |sum_j A_j exp(lam (t_j - tau))|, whose terms have modulus <= |A_j|: no
    overflow to inf * 0 = NaN when Re(lam) tau is large (a mode far above the
    model's, D52).  ``xp=np``: a concrete Shaper evaluated on the host (no eager XLA programs, D57).
    """
    if isinstance(x, Shaper):
        A, t = xp.asarray(x.amplitudes, dtype=float), xp.asarray(x.times, dtype=float)
        tau = xp.max(t, axis=-1, keepdims=True)
        lam = xp.asarray(lam)
        p = xp.sum(A * xp.exp(lam[..., None] * (t - tau)), axis=-1)
        return xp.abs(p) / xp.abs(xp.sum(A, axis=-1))
    p = x.transform(lam)
    return jnp.abs(p) * jnp.exp(-jnp.real(lam) * x.duration) / jnp.abs(x.distance)


def vibration_curve(x, omega, zeta):
    """r -> V(r omega) at the model's damping (the sensitivity curve of Fig. 2.5, as a function)."""
    return lambda r: vibration_at_pole(x, pole(r * omega, zeta))


# ----------------------------------------------------------------------------- band scan
@dataclasses.dataclass(frozen=True)
class BandSpec:
    """Static options of the band scan (hashable; one compiled kernel per distinct spec).

    ``kind`` (one of :data:`KINDS`), ``window`` (scanned range of r =
    actual/modelled frequency), ``n_grid`` (scan points), ``hump_tol`` (a hump
    whose peak exceeds vtol by at most ``hump_tol * vtol`` touches, it does not
    cross), ``max_crossings`` (total kind: crossings refined).
    """

    kind: str = "contiguous"
    window: tuple = (0.0, 2.0)
    n_grid: int = 8001
    hump_tol: float = 1e-6
    max_crossings: int = 64

    def grid(self):
        return jnp.linspace(self.window[0], self.window[1], self.n_grid)

    @property
    def bisections(self):
        return grid_bisections(self.window, self.n_grid)


def grid_bisections(window, n_grid):
    """Bisection steps that shrink one step of the scan grid below 2**-56 (a quarter ulp at r = 0.25): 45 for the
    default 8001 points on [0, 2] instead of the generic 60 -- every bracket the scans refine is one grid step
    wide, and further halvings only repeat an endpoint (D59)."""
    step = (float(window[1]) - float(window[0])) / (int(n_grid) - 1)
    return max(1, min(_BISECTIONS, math.ceil(math.log2(step) + 56)))


def refine_crossing(V, vtol, inside, outside, bisections=_BISECTIONS, newton=True):
    """Crossing of V = vtol between ``inside`` (V <= vtol) and ``outside``, with the IFT gradient.

    ``bisections`` steps (60 by default, below 1e-15 from any bracket in [0, 2]; the grid scans pass
    :func:`grid_bisections`), then one Newton step with the bisection result and the slope held constant: its
    value is the root to round-off and its derivative is -(dV/dtheta)/(dV/dr), the implicit-function theorem at
    the edge, in forward and reverse mode (docs/decisions.md D3).  ``newton=False``: the bisection's midpoint,
    no derivative (for value-only kernels; one copy of V and its JVP less to compile).
    """
    inside = jax.lax.stop_gradient(inside)
    outside = jax.lax.stop_gradient(outside)

    def body(_, io):
        a, b = io
        m = 0.5 * (a + b)
        above = jax.lax.stop_gradient(V(m)) > vtol
        return jnp.where(above, a, m), jnp.where(above, m, b)

    a, b = jax.lax.fori_loop(0, bisections, body, (inside, outside))
    r0 = jax.lax.stop_gradient(0.5 * (a + b))
    if not newton:
        return r0
    v0, slope = jax.jvp(V, (r0,), (jnp.ones_like(r0),))
    slope = jax.lax.stop_gradient(slope)
    safe = jnp.where(slope == 0, 1.0, slope)
    step = jnp.where(slope == 0, 0.0, (v0 - vtol) / safe)
    return r0 - step


def edge_brackets(ok, r):
    """The brackets of the two band edges around r = 1 on the scan's ``ok`` mask: (bad_l, bad_r, inside [2],
    outside [2]) -- right edge: the first grid point r >= 1 that is not ok; left edge: the last r < 1 that is not."""
    n_grid = r.shape[0]
    bad_r = (~ok) & (r >= 1.0)
    j = jnp.argmax(bad_r)
    prev = r[jnp.maximum(j - 1, 0)]
    bad_l = (~ok) & (r < 1.0)
    k = n_grid - 1 - jnp.argmax(bad_l[::-1])
    nxt = r[jnp.minimum(k + 1, n_grid - 1)]
    inside = jnp.stack([jnp.where(nxt <= 1.0, nxt, 1.0), jnp.where(prev >= 1.0, prev, 1.0)])
    outside = jnp.stack([r[k], r[j]])
    return bad_l, bad_r, inside, outside


def edges_from(roots, bad_l, bad_r, ok_model, window):
    """(lo, hi) from the two refined edge crossings (window bounds where no grid point is bad; 1 without a model)."""
    lo = jnp.where(jnp.any(bad_l), roots[0], window[0])
    hi = jnp.where(jnp.any(bad_r), roots[1], window[1])
    return jnp.where(ok_model, lo, 1.0), jnp.where(ok_model, hi, 1.0)


def crossing_brackets(ok, r, max_crossings):
    """Every change of the scan's ``ok`` mask (at most ``max_crossings``): (valid, a, b, ok_a, inside, outside)."""
    change = ok[:-1] != ok[1:]
    (idx,) = jnp.nonzero(change, size=max_crossings, fill_value=0)
    valid = jnp.arange(max_crossings) < jnp.sum(change)
    a, b = r[idx], r[idx + 1]
    ok_a = ok[idx]
    return valid, a, b, ok_a, jnp.where(ok_a, a, b), jnp.where(ok_a, b, a)


def total_from(ok, r, valid, a, b, ok_a, roots):
    """The total measure: whole grid steps inside the band plus the refined part of every crossing's step."""
    both = ok[:-1] & ok[1:]
    full = jnp.sum(jnp.where(both, r[1:] - r[:-1], 0.0))
    part = jnp.where(ok_a, roots - a, b - roots)
    return full + jnp.sum(jnp.where(valid, part, 0.0))


def refine_all(V, vtol, inside, outside, spec):
    # one vmapped refinement for every bracket (one copy of the kernel to compile)
    return jax.vmap(lambda i, o: refine_crossing(V, vtol, i, o, spec.bisections))(inside, outside)


def edges(x, omega, zeta, vtol, spec):
    """(r_lo, r_hi, model_ok): the contiguous band around r = 1 where V <= vtol.

    Both edges are 1 when V(1) > vtol (``model_ok`` False); an edge equal to a
    window bound means the window cut the band there.
    """
    V = vibration_curve(x, omega, zeta)
    r = spec.grid()
    thresh = vtol * (1.0 + spec.hump_tol)
    vg = jax.lax.stop_gradient(jax.vmap(V)(r))
    ok = vg <= thresh
    ok_model = jax.lax.stop_gradient(V(jnp.asarray(1.0))) <= thresh
    bad_l, bad_r, inside, outside = edge_brackets(ok, r)
    lo, hi = edges_from(refine_all(V, vtol, inside, outside, spec), bad_l, bad_r, ok_model, spec.window)
    return lo, hi, ok_model


def total_measure(x, omega, zeta, vtol, spec):
    """Measure of every r in the window with V <= vtol (the "total" kind)."""
    V = vibration_curve(x, omega, zeta)
    r = spec.grid()
    thresh = vtol * (1.0 + spec.hump_tol)
    vg = jax.lax.stop_gradient(jax.vmap(V)(r))
    ok = vg <= thresh
    valid, a, b, ok_a, inside, outside = crossing_brackets(ok, r, spec.max_crossings)
    return total_from(ok, r, valid, a, b, ok_a, refine_all(V, vtol, inside, outside, spec))


def width(kind, lo, hi):
    """Contiguous (hi - lo) or symmetric (2 min(1 - lo, hi - 1)) width of a band around r = 1."""
    if kind == "contiguous":
        return hi - lo
    return 2.0 * jnp.minimum(1.0 - lo, hi - 1.0)


def insensitivity_value(x, omega, zeta, vtol, spec):
    """The insensitivity of kind ``spec.kind`` (traceable; the jitted entry is :func:`insensitivity`)."""
    if spec.kind == "total":
        return total_measure(x, omega, zeta, vtol, spec)
    lo, hi, _ = edges(x, omega, zeta, vtol, spec)
    return width(spec.kind, lo, hi)


@functools.partial(jax.jit, static_argnames=("spec",))
def _insensitivity(x, omega, zeta, vtol, spec):
    return insensitivity_value(x, omega, zeta, vtol, spec)


def insensitivity(x, omega, zeta, vtol, spec):
    """Jitted :func:`insensitivity_value` (one compilation per spec and move structure; a concrete shaper is
    padded to its impulse-count bucket first, :func:`bucketed`)."""
    return _insensitivity(*_scan_args(x, omega, zeta, vtol), spec)


def all_kinds_value(x, omega, zeta, vtol, spec):
    """Every kind from one scan: dict kind -> value, plus ``lo``, ``hi``, ``model_ok`` and ``probe`` (V at r = 1
    and at the window's two ends, for :class:`~jshape.insensitivity.BandInfo`: in the same program, so a concrete
    call compiles nothing else; D68) (``spec.kind`` ignored).

    The rules of :func:`edges` and :func:`total_measure`, from one grid scan and one vmapped refinement of the two
    edges' and every crossing's brackets together: one copy of V's bisection and Newton step to compile instead
    of two (D116: 25-50 % less XLA compile time, the same values).
    """
    V = vibration_curve(x, omega, zeta)
    r = spec.grid()
    thresh = vtol * (1.0 + spec.hump_tol)
    ok = jax.lax.stop_gradient(jax.vmap(V)(r)) <= thresh
    probe = jax.lax.stop_gradient(jax.vmap(V)(jnp.asarray([1.0, spec.window[0], spec.window[1]])))
    ok_model = probe[0] <= thresh
    bad_l, bad_r, e_in, e_out = edge_brackets(ok, r)
    valid, a, b, ok_a, c_in, c_out = crossing_brackets(ok, r, spec.max_crossings)
    roots = refine_all(V, vtol, jnp.concatenate([e_in, c_in]), jnp.concatenate([e_out, c_out]), spec)
    lo, hi = edges_from(roots[:2], bad_l, bad_r, ok_model, spec.window)
    return {"contiguous": hi - lo, "symmetric": width("symmetric", lo, hi),
            "total": total_from(ok, r, valid, a, b, ok_a, roots[2:]), "lo": lo, "hi": hi, "model_ok": ok_model,
            "probe": probe}


def _all_kinds_sources():
    """What the every-kind scan is built from: the functions and classes of the modules a move's V traces through."""
    from . import commands, types, vibration

    return _exported.module_sources(sys.modules[__name__], commands, types, vibration)


#: The every-kind scan behind ``jshape.insensitivity`` / ``insensitivities`` / ``band_info`` and the tables: jitted,
#: and exported ahead of time for the structures of the catalog, the tables and the README (a shaper per impulse
#: bucket, the thesis's commands), so a fresh process skips its tracing and lowering (docs/decisions.md D63).
_all_kinds = _exported.ShapeKeyed("all_kinds", all_kinds_value, _all_kinds_sources, static_argnames=("spec",))


#: Impulse counts a concrete shaper is padded to before the every-kind scan (then multiples of 64).
IMPULSE_BUCKETS = (4, 8, 16, 32, 64)


def bucketed(x):
    """A concrete one-move :class:`Shaper` padded with zero impulses to the next of :data:`IMPULSE_BUCKETS`.

    The padding impulses sit at the shaper's first time with amplitude 0, so P(lam) gains exact zeros and the
    largest time (eq. 2.9's normalisation) and the amplitude sum are unchanged: eq. 2.6 is the same sum, only
    XLA may add it in another order (over the catalog, insensitivities and edges moved by at most 3.5e-16;
    tests/test_insensitivity.py).  One compiled scan then serves every impulse count of a bucket (a ZV, ZVD and
    ZVDD share one; before, each count compiled its own, ~2 s cold).  Anything else -- traced values, batches,
    commands -- is returned as it is (padding is for concrete evaluations only: a gradient through max(times)
    would split at the tie of a one-impulse shaper).
    """
    if type(x) is not Shaper or isinstance(x.times, jax.core.Tracer) or isinstance(x.amplitudes, jax.core.Tracer):
        return x
    t, a = np.asarray(x.times), np.asarray(x.amplitudes)
    if t.ndim != 1:
        return x
    n = t.size
    m = next((b for b in IMPULSE_BUCKETS if n <= b), -(-n // 64) * 64)
    if m == n:
        return x
    pad = m - n
    return Shaper(*_v.device_arrays(np.concatenate([a, np.zeros(pad)]), np.concatenate([t, np.full(pad, t.min())])))


def _strong(v):
    """A concrete scalar as a strongly typed float64 array (weak-typed Python floats would compile a second
    program for the same shapes)."""
    if isinstance(v, jax.core.Tracer) or (isinstance(v, jax.Array) and v.dtype == np.float64 and not v.weak_type):
        return v
    return np.asarray(v, dtype=np.float64)  # a host scalar: no eager conversion program (D57)


def _scan_args(x, omega, zeta, vtol):
    """The band scans' arguments as their jitted kernels take them: the shaper bucketed, the scalars strong."""
    return bucketed(x), _strong(omega), _strong(zeta), _strong(vtol)


def all_kinds(x, omega, zeta, vtol, spec):
    """Jitted :func:`all_kinds_value`; a concrete shaper is padded first (:func:`bucketed`)."""
    return _all_kinds(*_scan_args(x, omega, zeta, vtol), spec=spec)


@functools.partial(jax.jit, static_argnames=("spec",))
def _band_edges(x, omega, zeta, vtol, spec):
    lo, hi, ok = edges(x, omega, zeta, vtol, spec)
    return jnp.stack([lo, hi]), ok


def band_edges(x, omega, zeta, vtol, spec):
    """Jitted :func:`edges` as (array [lo, hi], model_ok); a concrete shaper is padded first (:func:`bucketed`)."""
    return _band_edges(*_scan_args(x, omega, zeta, vtol), spec)

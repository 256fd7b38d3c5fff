"""The thesis's impulse-shaper catalog (chapter 2, section 2.5.1-2.5.2).

Closed forms are exact for every zeta (ZV family, MIS) or for zeta = 0 (EI,
2H-EI, 3H-EI).  Damped EI-type shapers and all negative shapers are built from
*published curve fits*; those functions say so, and give the fit's validity
range.  For exact solutions at any zeta and vtol use :mod:`jshape.design`.

Periods: ``T_d = 2*pi/(omega*sqrt(1-zeta^2))`` (damped period, eq. 2.11) for
the closed forms and eq. 2.17; the tables 2.1-2.4 state ``T_d = 2*pi/omega``
(the undamped period) and are evaluated as printed; see ``docs/errata.md``.

Concrete arguments are evaluated in NumPy and the shaper is handed over as JAX arrays: a closed form is a few
microseconds of host arithmetic, where the same expressions in eager ``jax.numpy`` compiled one small XLA program
per operation and shape (about a dozen per constructor, 3-40 ms each in a fresh process; docs/decisions.md
D57).  Under ``jit``/``vmap``/``grad`` (traced arguments) the same code runs in ``jax.numpy``.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .types import Shaper
from . import validation as _v


_NO_VTOL = object()


def _checked(omega, zeta, vtol=_NO_VTOL):
    _v.check_positive("omega", omega)
    _v.check_zeta(zeta)
    if vtol is not _NO_VTOL:
        _v.check_vtol(vtol)
    xp = _v.namespace(omega, zeta, None if vtol is _NO_VTOL else vtol)
    return xp.asarray(omega, dtype=float), xp.asarray(zeta, dtype=float), xp


def _shaper(amps, times):
    """The Shaper of NumPy (concrete) or traced arrays, as JAX arrays (a transfer, no compilation)."""
    return Shaper(*_v.device_arrays(amps, times))


def _damped_period(omega, zeta, xp):
    return 2.0 * xp.pi / (omega * xp.sqrt(1.0 - zeta**2))


def damped_period(omega, zeta=0.0):
    """T_d = 2 pi / (omega sqrt(1 - zeta^2)) (eq. 2.11)."""
    return _damped_period(omega, zeta, jnp)


def _K(zeta, xp):
    """K = exp(-zeta pi / sqrt(1 - zeta^2)) (eq. 2.11)."""
    return xp.exp(-zeta * xp.pi / xp.sqrt(1.0 - zeta**2))


# --------------------------------------------------------------------- ZV family
def zv_derivative(omega, zeta=0.0, order=0):
    """ZV shaper with ``order`` zero frequency-derivatives (eq. 2.11, 2.13-2.15).

    ``order=0`` is ZV, 1 is ZVD, 2 ZVDD, 3 ZVDDD; in general ``order+1``-fold
    convolution of ZV: amplitudes C(n,k) K^k / (1+K)^n at times k T_d / 2,
    n = order + 1.  Exact for every zeta in [0, 1).
    """
    order = _v.check_count("order", order, minimum=0)
    omega, zeta, xp = _checked(omega, zeta)
    n = order + 1
    K = _K(zeta, xp)
    k = xp.arange(n + 1, dtype=float)
    binom = xp.asarray([math.comb(n, i) for i in range(n + 1)], dtype=float)
    amps = binom * K[..., None] ** k / (1.0 + K[..., None]) ** n
    times = k * _damped_period(omega, zeta, xp)[..., None] / 2.0
    return _shaper(amps, times)


def zv(omega, zeta=0.0):
    """Zero-vibration shaper, eq. 2.11: [1, K]/(1+K) at [0, T_d/2]."""
    return zv_derivative(omega, zeta, 0)


def zvd(omega, zeta=0.0):
    """Zero-vibration-and-derivative shaper, eq. 2.13."""
    return zv_derivative(omega, zeta, 1)


def zvdd(omega, zeta=0.0):
    """ZVDD shaper, eq. 2.14."""
    return zv_derivative(omega, zeta, 2)


def zvddd(omega, zeta=0.0):
    """ZVDDD shaper, eq. 2.15."""
    return zv_derivative(omega, zeta, 3)


# --------------------------------------------------------------------- MIS
def mis_zv(omega, zeta=0.0, n=3):
    """N-impulse modified-input-shaping ZV shaper (Shan et al. 2005), eq. 2.23-2.24.

    Amplitudes K_m^i / sum_j K_m^j with K_m = exp(-2 zeta pi / (N sqrt(1-zeta^2))),
    times i T_d / N, i = 0..N-1.  Exact zero vibration for every zeta.
    """
    n = _v.check_count("n", n, minimum=2)
    omega, zeta, xp = _checked(omega, zeta)
    i = xp.arange(n, dtype=float)
    km = xp.exp(-2.0 * zeta * xp.pi / (n * xp.sqrt(1.0 - zeta**2)))
    w = km[..., None] ** i
    amps = w / xp.sum(w, axis=-1, keepdims=True)
    times = i * _damped_period(omega, zeta, xp)[..., None] / n
    return _shaper(amps, times)


def mis_zvd(omega, zeta=0.0, n=2, m=3):
    """N x M-impulse MIS-ZVD: convolution of MIS-ZV(N) and MIS-ZV(M) (section 2.5.1.5).

    2 x 2 is the ZVD shaper.  The thesis's "MISZVD6" is 2 x 3.
    """
    from .vibration import convolve

    return convolve(mis_zv(omega, zeta, n), mis_zv(omega, zeta, m))


# --------------------------------------------------------------------- EI family
def _poly(coeffs, x):
    return sum(c * x**i for i, c in enumerate(coeffs))


def ei(omega, zeta=0.0, vtol=0.05):
    """Extra-insensitive shaper: three impulses, hump of height ``vtol`` at omega.

    zeta = 0: exact closed form eq. 2.16, [(1+V)/4, (1-V)/2, (1+V)/4] at
    [0, T_d/2, T_d] (the thesis prints the middle amplitude as (1-V)/4, which
    does not sum to one; see docs/errata.md).
    zeta > 0: **published curve fit** eq. 2.17-2.18 (Singhose et al. 1994),
    fitted for 0 <= zeta <= 0.3 and 0 <= vtol <= 0.15; outside that range the
    shaper is an extrapolation.  Exact solutions: ``jshape.design.solve("ei", ...)``.
    The fit can miss its own tolerance at the model: at vtol = 5 % it has
    V(1) > 5 % for zeta of about 0.04 to 0.15 (5.06 % at zeta = 0.1), where its
    insensitivity is 0; :func:`jshape.insensitivity` warns (``BandWarning``) and
    :func:`jshape.band_info` flags it ("model_miss").
    """
    omega, zeta, xp = _checked(omega, zeta, vtol)
    V = xp.asarray(vtol, dtype=float)
    Td = _damped_period(omega, zeta, xp)
    a1 = 0.24968 + 0.24961 * V + 0.80008 * zeta + 1.23328 * V * zeta + 0.49599 * zeta**2 + 3.17316 * V * zeta**2
    a3 = 0.25149 + 0.21474 * V - 0.83249 * zeta + 1.41498 * V * zeta + 0.85181 * zeta**2 - 4.90094 * V * zeta**2
    t2 = (
        0.49990
        + 0.46159 * V * zeta
        + 4.26169 * V * zeta**2
        + 1.75601 * V * zeta**3
        + 8.57843 * V**2 * zeta
        - 108.644 * V**2 * zeta**2
        + 336.989 * V**2 * zeta**3
    )
    exact = zeta == 0.0
    a1 = xp.where(exact, (1.0 + V) / 4.0, a1)
    a3 = xp.where(exact, (1.0 + V) / 4.0, a3)
    t2 = xp.where(exact, 0.5, t2)
    a1, a3, t2, Td = xp.broadcast_arrays(a1, a3, t2, Td)
    amps = xp.stack([a1, 1.0 - a1 - a3, a3], axis=-1)
    times = xp.stack([xp.zeros_like(Td), t2 * Td, Td], axis=-1)
    return _shaper(amps, times)


# Table 2.1 (Singhose et al. 1994; Vaughan et al. 2008), vtol = 5 %:
# rows t_2.. and A_1.., columns M0..M3, t_i = (M0 + M1 z + M2 z^2 + M3 z^3) T_d.
TABLE_2_1 = {
    "ei2h": {
        "t": [
            (0.0, 0.0, 0.0, 0.0),
            (0.49890, 0.16270, -0.54262, 6.16180),
            (0.99748, 0.18382, -1.58270, 8.17120),
            (1.49920, -0.09297, -0.28338, 1.85710),
        ],
        "A": [
            (0.16054, 0.76699, 2.26560, -1.22750),
            (0.33911, 0.45081, -2.58080, 1.73650),
            (0.34089, -0.61533, -0.68765, 0.42261),
            (0.15997, -0.60246, 1.00280, -0.93145),
        ],
        "zeta_max": 0.3,
    },
    "ei3h": {
        "t": [
            (0.0, 0.0, 0.0, 0.0),
            (0.49974, 0.23834, 0.44559, 12.4720),
            (0.99849, 0.29808, -2.36460, 23.3990),
            (1.49870, 0.10306, -2.01390, 17.0320),
            (1.99960, -0.28231, 0.61536, 5.40450),
        ],
        "A": [
            (0.11275, 0.76632, 3.29160, -1.44380),
            (0.23698, 0.61164, -2.57850, 4.85220),
            (0.30008, -0.19062, -2.14560, 0.13744),
            (0.23775, -0.73297, 0.46885, -2.08650),
            (0.11244, -0.45439, 0.96382, -1.46000),
        ],
        "zeta_max": 0.2,
    },
}


def _fit_shaper(table, omega, zeta, xp, amplitudes=None, basis_power=1):
    """Evaluate a published fit t_i = poly(zeta) * 2 pi / omega (and A_i = poly(zeta)): (amplitudes, times)."""
    T = 2.0 * xp.pi / omega
    x = zeta**basis_power
    times = xp.stack(xp.broadcast_arrays(*[_poly(c, x) * T for c in table["t"]]), axis=-1)
    if amplitudes is None:
        amps = xp.stack(xp.broadcast_arrays(*[_poly(c, x) + 0.0 * T for c in table["A"]]), axis=-1)
    else:
        amps = xp.broadcast_to(xp.asarray(amplitudes, dtype=float), times.shape)
    return amps, times


def _check_fit_vtol(vtol, name, closed_form_at_zero=True):
    if not _v.is_traced(vtol) and abs(float(vtol) - 0.05) > 1e-12:
        hint = "use zeta=0 for the closed form at any vtol, or " if closed_form_at_zero else "use "
        raise ValueError(
            f"vtol={float(vtol)!r} is invalid for the published {name} fit: allowed value is 0.05 "
            f"({hint}jshape.design.solve('{name.replace('_', '-')}', ...) for other tolerances)"
        )


def _exact_or_fit(exact, name, omega, zeta, vtol, xp):
    """The undamped closed form ``exact`` (amplitudes, times) where zeta == 0, the published Table 2.1 fit
    elsewhere (5 % only)."""
    if not _v.is_traced(zeta) and float(np.max(zeta)) == 0.0:
        return _shaper(*exact)
    _check_fit_vtol(vtol, name)
    amps, times = _fit_shaper(TABLE_2_1[name], omega, zeta, xp)
    use = (zeta == 0.0)[..., None]
    return _shaper(xp.where(use, exact[0], amps), xp.where(use, exact[1], times))


def ei2h(omega, zeta=0.0, vtol=0.05):
    """Two-hump EI shaper (four impulses, duration 1.5 T_d).

    zeta = 0: exact closed form eq. 2.19-2.20 at any vtol, amplitudes
    [A1, 1/2 - A1, 1/2 - A1, A1] at [0, 0.5, 1, 1.5] T_d,
    A1 = (3X^2 + 2X + 3V^2)/(16X), X = (V^2 (sqrt(1-V^2) + 1))^(1/3).
    zeta > 0: **published curve fit** Table 2.1, valid for vtol = 5 % and
    0 <= zeta <= 0.3 (max error < 0.5 % claimed).
    """
    omega, zeta, xp = _checked(omega, zeta, vtol)
    V = xp.asarray(vtol, dtype=float)
    X = (V**2 * (xp.sqrt(1.0 - V**2) + 1.0)) ** (1.0 / 3.0)
    a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
    T = 2.0 * xp.pi / omega
    a1, T = xp.broadcast_arrays(a1, T)
    exact = (xp.stack([a1, 0.5 - a1, 0.5 - a1, a1], axis=-1), xp.stack([0 * T, 0.5 * T, T, 1.5 * T], axis=-1))
    return _exact_or_fit(exact, "ei2h", omega, zeta, vtol, xp)


def ei3h(omega, zeta=0.0, vtol=0.05):
    """Three-hump EI shaper (five impulses, duration 2 T_d).

    zeta = 0: exact closed form eq. 2.21-2.22 at any vtol, amplitudes
    [A1, (1-V)/4, 1 - 2(A1 + A2), (1-V)/4, A1] at [0, .5, 1, 1.5, 2] T_d,
    A1 = (1 + 3V + 2 sqrt(2V(V+1)))/16.
    zeta > 0: **published curve fit** Table 2.1, valid for vtol = 5 % and
    0 <= zeta <= 0.2 (max error < 0.4 % claimed).
    """
    omega, zeta, xp = _checked(omega, zeta, vtol)
    V = xp.asarray(vtol, dtype=float)
    a1 = (1 + 3 * V + 2 * xp.sqrt(2 * V * (V + 1))) / 16
    a2 = (1 - V) / 4
    T = 2.0 * xp.pi / omega
    a1, a2, T = xp.broadcast_arrays(a1, a2, T)
    exact = (xp.stack([a1, a2, 1 - 2 * (a1 + a2), a2, a1], axis=-1),
             xp.stack([0 * T, 0.5 * T, T, 1.5 * T, 2 * T], axis=-1))
    return _exact_or_fit(exact, "ei3h", omega, zeta, vtol, xp)


# --------------------------------------------------------------------- negative shapers
PS = "ps"
UM = "um"


def _alternating(n, magnitude):
    return [1.0] + [(-1.0) ** i * magnitude for i in range(1, n)]


# Tables 2.2-2.4 (Singhose et al. 1997; Singhose 1997): t_j rows, columns M0..M3,
# t_j = (M0 + M1 z + M2 z^2 + M3 z^3) * 2 pi / omega.  Amplitudes follow the
# partial-sum rule [1, -2, 2, ...] or the unity-magnitude rule [1, -1, 1, ...].
# For the two-hump shapers the thesis's Table 2.4 swaps the amplitude columns;
# the rows below carry the corrected amplitudes (docs/errata.md, E4).
TABLE_NEGATIVE = {
    "ps_zv": {"rule": PS, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.20970, 0.22441, 0.08028, 0.23124), (0.29013, 0.09557, 0.10346, 0.24624)]},
    "um_zv": {"rule": UM, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.16658, 0.29277, 0.07544, 0.21335), (0.33323, 0.00533, 0.17914, 0.20125)]},
    "ps_zvd": {"rule": PS, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.15234, 0.23397, 0.15168, 0.21310), (0.27731, 0.11147, 0.04614, 0.28786),
        (0.63114, 0.34930, 0.11840, 0.52558), (0.67878, 0.19411, 0.27432, 0.48505)]},
    "um_zvd": {"rule": UM, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.08945, 0.28411, 0.23013, 0.16401), (0.36613, -0.08833, 0.24048, 0.17001),
        (0.64277, 0.29103, 0.23262, 0.43784), (0.73228, 0.00992, 0.49385, 0.38633)]},
    "ps_ei": {"rule": PS, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.15631, 0.26556, 0.05324, 0.69457), (0.28080, 0.13931, -0.05627, 0.75423),
        (0.63427, 0.34142, 0.15371, 0.32904), (0.68410, 0.18498, 0.31059, 0.28565)]},
    "um_ei": {"rule": UM, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.09374, 0.31903, 0.13582, 0.65274), (0.36798, -0.05894, 0.13641, 0.63266),
        (0.64256, 0.28595, 0.26334, 0.24999), (0.73664, 0.00162, 0.52749, 0.19208)]},
    "ps_ei2h": {"rule": PS, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.12952, 0.29981, 0.08010, 1.7913), (0.27452, 0.22452, -0.20059, 1.8933),
        (0.58235, 0.51403, -0.00620, 1.6106), (0.68355, 0.26308, 0.08029, 1.7095),
        (1.08870, 0.39342, 0.14197, 0.48868), (1.12080, 0.25926, 0.35816, 0.35035)]},
    "um_ei2h": {"rule": UM, "zeta_max": 0.3, "t": [
        (0, 0, 0, 0), (0.05970, 0.31360, 0.31759, 1.5872), (0.40067, -0.08570, 0.14685, 1.6059),
        (0.59292, 0.38625, 0.34296, 1.2889), (0.78516, -0.08828, 0.54174, 1.3883),
        (1.12640, 0.20919, 0.44217, 0.30771), (1.18640, -0.02993, 0.79859, 0.10478)]},
}


def negative_amplitudes(rule, n):
    """Amplitudes of an n-impulse negative shaper under the PS (eq. 2.26) or UM (eq. 2.27) rule."""
    _v.check_choice("rule", rule, (PS, UM))
    return _alternating(n, 2.0 if rule == PS else 1.0)


def _negative(name, omega, zeta, vtol=_NO_VTOL):
    omega, zeta, xp = _checked(omega, zeta, vtol)
    if vtol is not _NO_VTOL:
        _check_fit_vtol(vtol, name, closed_form_at_zero=False)
    row = TABLE_NEGATIVE[name]
    return _shaper(*_fit_shaper(row, omega, zeta, xp, amplitudes=negative_amplitudes(row["rule"], len(row["t"]))))


def _negative_doc(name, table, kind):
    row = TABLE_NEGATIVE[name]
    rule = "partial-sum (eq. 2.25-2.26)" if row["rule"] == PS else "unity-magnitude (eq. 2.27)"
    return (
        f"{kind} shaper under the {rule} amplitude constraint.\n\n"
        f"Built from the **published curve fit** of {table} (Singhose et al. 1997),\n"
        f"valid for 0 <= zeta <= {row['zeta_max']} (max error < 0.5 % claimed), times\n"
        f"t_j = (M0 + M1 z + M2 z^2 + M3 z^3) 2 pi / omega"
        + (", vtol = 5 % only." if "EI" in kind else ".")
        + "\nExact solutions at any zeta: ``jshape.design.solve`` (issue 3)."
    )


def ps_zv(omega, zeta=0.0):
    return _negative("ps_zv", omega, zeta)


def um_zv(omega, zeta=0.0):
    return _negative("um_zv", omega, zeta)


def ps_zvd(omega, zeta=0.0):
    return _negative("ps_zvd", omega, zeta)


def um_zvd(omega, zeta=0.0):
    return _negative("um_zvd", omega, zeta)


def ps_ei(omega, zeta=0.0, vtol=0.05):
    return _negative("ps_ei", omega, zeta, vtol)


def um_ei(omega, zeta=0.0, vtol=0.05):
    return _negative("um_ei", omega, zeta, vtol)


def ps_ei2h(omega, zeta=0.0, vtol=0.05):
    return _negative("ps_ei2h", omega, zeta, vtol)


def um_ei2h(omega, zeta=0.0, vtol=0.05):
    return _negative("um_ei2h", omega, zeta, vtol)


ps_zv.__doc__ = _negative_doc("ps_zv", "Table 2.2", "Negative ZV")
um_zv.__doc__ = _negative_doc("um_zv", "Table 2.2", "Negative ZV")
ps_zvd.__doc__ = _negative_doc("ps_zvd", "Table 2.3", "Negative ZVD")
um_zvd.__doc__ = _negative_doc("um_zvd", "Table 2.3", "Negative ZVD")
ps_ei.__doc__ = _negative_doc("ps_ei", "Table 2.4", "Negative EI")
um_ei.__doc__ = _negative_doc("um_ei", "Table 2.4", "Negative EI")
ps_ei2h.__doc__ = _negative_doc("ps_ei2h", "Table 2.4 (amplitude rows corrected)", "Negative two-hump EI")
um_ei2h.__doc__ = _negative_doc("um_ei2h", "Table 2.4 (amplitude rows corrected)", "Negative two-hump EI")


#: Every catalog entry by CLI name, with the keyword arguments it accepts.
CATALOG = {
    "zv": (zv, ()), "zvd": (zvd, ()), "zvdd": (zvdd, ()), "zvddd": (zvddd, ()),
    "ei": (ei, ("vtol",)), "ei2h": (ei2h, ("vtol",)), "ei3h": (ei3h, ("vtol",)),
    "mis_zv": (mis_zv, ("n",)), "mis_zvd": (mis_zvd, ("n", "m")),
    "ps_zv": (ps_zv, ()), "um_zv": (um_zv, ()), "ps_zvd": (ps_zvd, ()), "um_zvd": (um_zvd, ()),
    "ps_ei": (ps_ei, ("vtol",)), "um_ei": (um_ei, ("vtol",)),
    "ps_ei2h": (ps_ei2h, ("vtol",)), "um_ei2h": (um_ei2h, ("vtol",)),
}

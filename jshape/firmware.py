"""Named shapers exactly as the firmware implements them, and the audit against exact solutions (layer 4).

Sources read (with the search tools; docs/results/audit.md quotes the lines):

Klipper, ``klippy/extras/shaper_defs.py`` (mainline)
    zv, zvd (eq. 2.11, 2.13, exact), mzv (Klipper's own, exact zero at the model), and ei,
    2hump_ei, 3hump_ei built from the *undamped* closed forms (eq. 2.16, 2.19-2.22, vtol 5 %)
    with impulse j scaled by K^j -- an approximation for zeta > 0.  See :mod:`jshape.klipper`.
RepRapFirmware, ``src/Movement/AxisShaper.cpp`` (``AxisShaper::Configure``, M593) and ``AxisShaper.h``
    ``MaxExtraImpulses = 4`` (so at most 5 impulses); each type stored as ``coefficients[i]``
    (the acceleration fraction during segment i, i.e. the partial sum A_1 + ... + A_{i+1}) and
    ``durations[i]`` (segment lengths, t_{i+2} - t_{i+1}).  zvd, zvdd, zvddd: exact K forms;
    mzv: Klipper's amplitudes *in reverse order* (``coefficients[0] = a3/sum``: the small
    impulse first); ei2, ei3: Table 2.1's fits (cumulative amplitudes, time differences) times
    the *damped* period ``1/(F sqrt(1 - S^2))`` although the table is for T_d = 2 pi/omega
    (errata E29), and ei3's t_5 with the printed M_2 = +0.61536 (errata E26: -0.61536); the
    last amplitude is whatever makes the sum 1.
Marlin, ``Marlin/src/module/stepper.cpp`` (``set_shaping_damping_ratio``, ``set_shaping_frequency``; M593)
    ZV with ``factor2 = floor(64.44056192 - 99.02008832 z - 7.58095488 z^2 + 43.073216 z^3)``
    of 128 (a cubic fit of 128 K/(1+K), then floored) and delay ``(STEPPER_TIMER_RATE/2)/F``,
    i.e. T_2 = 1/(2F) with F the frequency the user gives (M593 F, "damping frequency").
Marlin FT Motion, ``Marlin/src/module/ft_motion.cpp`` (``updateShapingA``, ``updateShapingN``)
    ZV, ZVD, EI, 2HEI, 3HEI (undamped closed forms scaled by K, normalised) and MZV with
    amplitudes [1, sqrt(2) K, K^2]/sum at 0.375 and 0.75 T_d -- K = exp(-zeta pi/sqrt(1-zeta^2))
    where the 0.375 T_d spacing needs K^0.75; impulse times rounded to the FTM_FS = 1000 Hz grid.

:func:`audit` evaluates each at design damping ratios against jshape's exact solution of the
same constraints (:func:`jshape.design.solve`; ZV-type closed forms are exact): residual
vibration at the model (eq. 2.6), the worst vibration inside the exact shaper's 5 % band, the
contiguous 5 % insensitivity, and the duration.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from . import klipper as _klipper

__all__ = ["FirmwareShaper", "klipper_shaper", "rrf_shaper", "rrf_from_coefficients", "marlin_zv",
           "marlin_ft_shaper", "FIRMWARE_SHAPERS", "firmware_shaper", "audit", "AuditRow", "EXACT_FAMILY",
           "RRF_MAX_IMPULSES", "RRF_TYPES"]

#: ``AxisShaper::MaxExtraImpulses = 4`` -> at most 5 impulses in a RepRapFirmware shaper.
RRF_MAX_IMPULSES = 5
RRF_TYPES = ("zvd", "zvdd", "zvddd", "mzv", "ei2", "ei3")
#: Marlin FT Motion's default sample rate FTM_FS (Hz): impulse times are rounded to 1/FTM_FS.
FTM_FS = 1000.0


@dataclasses.dataclass(frozen=True)
class FirmwareShaper:
    """A firmware's shaper: amplitudes (summing to 1) and times [s], and what produced it."""

    firmware: str
    name: str
    freq: float
    zeta: float
    amplitudes: np.ndarray
    times: np.ndarray

    @property
    def shaper(self):
        import jax.numpy as jnp

        from .types import Shaper

        return Shaper(jnp.asarray(self.amplitudes), jnp.asarray(self.times))


def _real(name, x):
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}={x!r:.60} is invalid: allowed is a real number")
    return float(x)


def _check(freq, zeta, zmax=0.99):
    freq, zeta = _real("freq", freq), _real("zeta", zeta)
    if not (math.isfinite(freq) and freq > 0):
        raise ValueError(f"freq={freq!r} is invalid: allowed range is finite values > 0 Hz")
    if not (0.0 <= zeta <= zmax):
        raise ValueError(f"zeta={zeta!r} is invalid: allowed range is 0 <= zeta <= {zmax}")


def _norm(A, T):
    A = np.asarray(A, float)
    return A / A.sum(), np.asarray(T, float)


# ------------------------------------------------------------------ Klipper
def klipper_shaper(name, freq, zeta=_klipper.DEFAULT_DAMPING_RATIO) -> FirmwareShaper:
    """Klipper's ``shaper_type`` at ``shaper_freq`` and ``damping_ratio`` (shaper_defs.py)."""
    if not isinstance(name, str) or name not in _klipper._BY_NAME:
        raise ValueError(f"name={name!r} is invalid: allowed Klipper types are {', '.join(_klipper._BY_NAME)}")
    _check(freq, zeta, 1.0 - 1e-12)
    A, T = _klipper.get_shaper(name, freq, zeta)
    A, T = _norm(A, T)
    return FirmwareShaper("klipper", name, float(freq), float(zeta), A, T)


# ------------------------------------------------------------------ RepRapFirmware
_EI2 = ([0.16054, 0.76699, 2.26560, -1.22750], [0.33911, 0.45081, -2.58080, 1.73650],
        [0.34089, -0.61533, -0.68765, 0.42261])
_EI2_T = ([0.49890, 0.16270, -0.54262, 6.16180], [0.99748, 0.18382, -1.58270, 8.17120],
          [1.49920, -0.09297, -0.28338, 1.85710])
_EI3 = ([0.11275, 0.76632, 3.29160, -1.44380], [0.23698, 0.61164, -2.57850, 4.85220],
        [0.30008, -0.19062, -2.14560, 0.13744], [0.23775, -0.73297, 0.46885, -2.08650])
_EI3_T = ([0.49974, 0.23834, 0.44559, 12.4720], [0.99849, 0.29808, -2.36460, 23.3990],
          [1.49870, 0.10306, -2.01390, 17.0320], [1.99960, -0.28231, 0.61536, 5.40450])


def _poly(c, z):
    return c[0] + c[1] * z + c[2] * z * z + c[3] * z**3


def rrf_from_coefficients(coefficients, durations):
    """Impulses (A, T) of RRF's (coefficients, durations): A_1 = c_1, A_i = c_i - c_{i-1}, A_n = 1 - c_{n-1}."""
    c = np.asarray(coefficients, float)
    d = np.asarray(durations, float)
    if c.shape != d.shape or c.ndim != 1:
        raise ValueError(f"coefficients and durations must be 1-D of one length: got {c.shape} and {d.shape}")
    A = np.diff(np.concatenate([[0.0], c, [1.0]]))
    T = np.concatenate([[0.0], np.cumsum(d)])
    return A, T


def rrf_shaper(name, freq, zeta=0.1, *, fix_e26=False, undamped_period=False) -> FirmwareShaper:
    """RepRapFirmware's M593 P"name" F<freq> S<zeta> as ``AxisShaper::Configure`` computes it.

    ``fix_e26``: ei3 with Table 2.1's t_5 coefficient M_2 = -0.61536 (the corrected sign);
    ``undamped_period``: ei2/ei3 times on T_d = 1/freq as Table 2.1 states (errata E29) instead
    of RRF's damped period.  Both are counterfactuals for the audit; the defaults are RRF.
    """
    _check(freq, zeta)
    if name not in RRF_TYPES:
        raise ValueError(f"name={name!r} is invalid: allowed RepRapFirmware types are {', '.join(RRF_TYPES)}")
    s = math.sqrt(1.0 - zeta**2)
    damped_period = 1.0 / (freq * s)
    k = math.exp(-zeta * math.pi / s)
    if name == "mzv":
        k_mzv = math.exp(-zeta * 0.75 * math.pi / s)
        a1 = 1.0 - 0.5 * math.sqrt(2.0)
        a2 = (math.sqrt(2.0) - 1.0) * k_mzv
        a3 = a1 * k_mzv**2
        total = a1 + a2 + a3
        c = [a3 / total, (a2 + a3) / total]
        d = [0.375 * damped_period] * 2
    elif name in ("zvd", "zvdd", "zvddd"):
        order = {"zvd": 2, "zvdd": 3, "zvddd": 4}[name]
        j = (1.0 + k) ** order
        c, acc = [], 0.0
        for i in range(order):
            acc += math.comb(order, i) * k**i / j
            c.append(acc)
        d = [0.5 * damped_period] * order
    else:
        amps, times = (_EI2, _EI2_T) if name == "ei2" else (_EI3, _EI3_T)
        if name == "ei3" and fix_e26:
            times = times[:3] + ([1.99960, -0.28231, -0.61536, 5.40450],)
        period = 1.0 / freq if undamped_period else damped_period
        c = list(np.cumsum([_poly(a, zeta) for a in amps]))
        t = [0.0] + [_poly(tt, zeta) for tt in times]
        d = [(t[i + 1] - t[i]) * period for i in range(len(times))]
    A, T = rrf_from_coefficients(c, d)
    label = name + (" (E26 sign fixed)" if fix_e26 else "") + (" (undamped period)" if undamped_period else "")
    return FirmwareShaper("reprapfirmware", label, float(freq), float(zeta), A, T)


# ------------------------------------------------------------------ Marlin
def marlin_zv_factor2(zeta):
    """``Stepper::set_shaping_damping_ratio``: factor2 of 128 (the second impulse)."""
    if zeta <= 0.0:
        return 64.0
    if zeta >= 1.0:
        return 0.0
    f2 = 64.44056192 + -99.02008832 * zeta
    f2 += -7.58095488 * zeta**2
    f2 += 43.073216 * zeta**3
    return float(math.floor(f2))


def marlin_zv(freq, zeta=0.1) -> FirmwareShaper:
    """Marlin's M593 F<freq> D<zeta> (standard motion): amplitudes (128 - f2, f2)/128 at 0 and 1/(2 freq)."""
    _check(freq, zeta, 1.0)
    f2 = marlin_zv_factor2(zeta)
    A = np.asarray([128.0 - f2, f2]) / 128.0
    return FirmwareShaper("marlin", "zv", float(freq), float(zeta), A, np.asarray([0.0, 0.5 / freq]))


def marlin_ft_shaper(name, freq, zeta=0.1, vtol=0.05, *, fs=FTM_FS) -> FirmwareShaper:
    """Marlin FT Motion's ``updateShapingA``/``updateShapingN``: zv, zvd, ei, 2hei, 3hei, mzv.

    Times are ``round(k * 0.5 / f / df * fs) / fs`` (0.375 for mzv); ``fs=None`` keeps them exact.
    """
    _check(freq, zeta)
    df = math.sqrt(1.0 - zeta**2)
    K = math.exp(-zeta * math.pi / df)
    K2 = K * K
    if name == "zv":
        A, steps, unit = [1.0, K], 1, 0.5
    elif name == "zvd":
        A, steps, unit = [1.0, 2 * K, K2], 2, 0.5
    elif name == "ei":
        A, steps, unit = [0.25 * (1 + vtol), 0.5 * (1 - vtol) * K, 0.25 * (1 + vtol) * K2], 2, 0.5
    elif name == "2hei":
        v2 = vtol**2
        X = (v2 * (math.sqrt(1 - v2) + 1)) ** (1 / 3)
        a0 = (3 * X * X + 2 * X + 3 * v2) / (16 * X)
        a1 = (0.5 - a0) * K
        A, steps, unit = [a0, a1, a1 * K, a0 * K**3], 3, 0.5
    elif name == "3hei":
        a0 = 0.0625 * (1 + 3 * vtol + 2 * math.sqrt(2 * (vtol + 1) * vtol))
        a1 = 0.25 * (1 - vtol) * K
        A, steps, unit = [a0, a1, (0.5 * (1 + vtol) - 2 * a0) * K2, a1 * K2, a0 * K2 * K2], 4, 0.5
    elif name == "mzv":
        B = math.sqrt(2.0) * K
        A, steps, unit = [1.0, B, K2], 2, 0.375
    else:
        raise ValueError(f"name={name!r} is invalid: allowed FT Motion modes are zv, zvd, ei, 2hei, 3hei, mzv")
    n1 = unit / freq / df
    if fs is not None:
        n1 = round(n1 * fs) / fs
    T = np.arange(steps + 1) * n1
    A, T = _norm(A, T)
    return FirmwareShaper("marlin-ft", name, float(freq), float(zeta), A, T)


#: (firmware, name) -> (constructor(freq, zeta), exact jshape family or None, vtol, published zeta range)
FIRMWARE_SHAPERS = {
    ("klipper", "zv"): (lambda f, z: klipper_shaper("zv", f, z), "zv", 0.05, (0.0, 0.99)),
    ("klipper", "mzv"): (lambda f, z: klipper_shaper("mzv", f, z), None, 0.05, (0.0, 0.99)),
    ("klipper", "zvd"): (lambda f, z: klipper_shaper("zvd", f, z), "zvd", 0.05, (0.0, 0.99)),
    ("klipper", "ei"): (lambda f, z: klipper_shaper("ei", f, z), "ei", 0.05, (0.0, 0.4)),
    ("klipper", "2hump_ei"): (lambda f, z: klipper_shaper("2hump_ei", f, z), "ei2h", 0.05, (0.0, 0.3)),
    ("klipper", "3hump_ei"): (lambda f, z: klipper_shaper("3hump_ei", f, z), "ei3h", 0.05, (0.0, 0.2)),
    ("reprapfirmware", "zvd"): (lambda f, z: rrf_shaper("zvd", f, z), "zvd", 0.05, (0.0, 0.99)),
    ("reprapfirmware", "zvdd"): (lambda f, z: rrf_shaper("zvdd", f, z), "zvdd", 0.05, (0.0, 0.99)),
    ("reprapfirmware", "zvddd"): (lambda f, z: rrf_shaper("zvddd", f, z), "zvddd", 0.05, (0.0, 0.99)),
    ("reprapfirmware", "mzv"): (lambda f, z: rrf_shaper("mzv", f, z), None, 0.05, (0.0, 0.99)),
    ("reprapfirmware", "ei2"): (lambda f, z: rrf_shaper("ei2", f, z), "ei2h", 0.05, (0.0, 0.3)),
    ("reprapfirmware", "ei3"): (lambda f, z: rrf_shaper("ei3", f, z), "ei3h", 0.05, (0.0, 0.2)),
    ("reprapfirmware", "ei3 (E26 sign fixed)"): (lambda f, z: rrf_shaper("ei3", f, z, fix_e26=True), "ei3h", 0.05,
                                                 (0.0, 0.2)),
    ("reprapfirmware", "ei3 (E26 fixed, undamped period)"): (
        lambda f, z: rrf_shaper("ei3", f, z, fix_e26=True, undamped_period=True), "ei3h", 0.05, (0.0, 0.2)),
    ("reprapfirmware", "ei2 (undamped period)"): (lambda f, z: rrf_shaper("ei2", f, z, undamped_period=True),
                                                  "ei2h", 0.05, (0.0, 0.3)),
    ("marlin", "zv"): (lambda f, z: marlin_zv(f * math.sqrt(1 - z * z), z), "zv", 0.05, (0.0, 0.99)),
    ("marlin", "zv (F = natural frequency)"): (lambda f, z: marlin_zv(f, z), "zv", 0.05, (0.0, 0.99)),
    ("marlin-ft", "zv"): (lambda f, z: marlin_ft_shaper("zv", f, z), "zv", 0.05, (0.0, 0.99)),
    ("marlin-ft", "zvd"): (lambda f, z: marlin_ft_shaper("zvd", f, z), "zvd", 0.05, (0.0, 0.99)),
    ("marlin-ft", "ei"): (lambda f, z: marlin_ft_shaper("ei", f, z), "ei", 0.05, (0.0, 0.4)),
    ("marlin-ft", "2hei"): (lambda f, z: marlin_ft_shaper("2hei", f, z), "ei2h", 0.05, (0.0, 0.3)),
    ("marlin-ft", "3hei"): (lambda f, z: marlin_ft_shaper("3hei", f, z), "ei3h", 0.05, (0.0, 0.2)),
    ("marlin-ft", "mzv"): (lambda f, z: marlin_ft_shaper("mzv", f, z), None, 0.05, (0.0, 0.99)),
}
#: The exact reference of shapers without a thesis family (mzv): Klipper's mzv, exact zero vibration.
EXACT_FAMILY = {name: fam for (_, name), (_, fam, _, _) in FIRMWARE_SHAPERS.items()}


def firmware_shaper(firmware, name, freq, zeta=0.1) -> FirmwareShaper:
    """A shaper of :data:`FIRMWARE_SHAPERS` by firmware and name.

    Marlin's standard ZV takes the *damped* ringing frequency as its F (its delay is 1/(2F));
    here ``freq`` is the mode's natural frequency and is converted, as jshape's export does.
    """
    key = (firmware, name)
    if key not in FIRMWARE_SHAPERS:
        known = ", ".join(f"{a}:{b}" for a, b in FIRMWARE_SHAPERS)
        raise ValueError(f"shaper {firmware}:{name} is invalid: allowed values are {known}")
    return FIRMWARE_SHAPERS[key][0](float(freq), float(zeta))


# ------------------------------------------------------------------ audit
@dataclasses.dataclass(frozen=True)
class AuditRow:
    """One firmware shaper at one design damping ratio, against jshape's exact solution."""

    firmware: str
    name: str
    zeta: float
    vibration_at_model: float
    exact_vibration_at_model: float
    worst_in_exact_band: float
    insensitivity: float
    exact_insensitivity: float
    duration: float
    exact_duration: float
    exact_family: Optional[str]

    def to_dict(self):
        return {k: (v if isinstance(v, (str, type(None))) else float(v)) for k, v in dataclasses.asdict(self).items()}


def _exact(family, zeta, vtol):
    """jshape's exact shaper at omega = 2 pi (1 Hz) for the family, or None where it does not converge."""
    from . import design as D

    res = D.solve(family, 2 * math.pi, float(zeta), float(vtol), on_fail="ignore")
    if not bool(np.asarray(res.converged)):
        return None
    return np.asarray(res.shaper.amplitudes), np.asarray(res.shaper.times)


def audit(firmwares=("klipper", "reprapfirmware", "marlin", "marlin-ft"), zetas=None, names=None, vtol=0.05,
          progress=None) -> list:
    """Audit rows for every firmware shaper at the design damping ratios ``zetas`` (default 0..0.3
    within each shaper's published range), at 1 Hz (every metric here is frequency-free).

    The exact reference is :func:`jshape.design.solve` of the same family (mzv: Klipper's own
    K-scaled mzv, which has exactly zero vibration at the model for every zeta).
    """
    import jax.numpy as jnp

    import jshape
    from .types import Shaper

    if zetas is None:
        zetas = np.round(np.arange(0.0, 0.301, 0.05), 10)
    rows = []
    r = np.linspace(0.0, 2.0, 4001)
    for (fw, name), (ctor, family, vt, (zlo, zhi)) in FIRMWARE_SHAPERS.items():
        if fw not in firmwares or (names is not None and name not in names):
            continue
        for z in zetas:
            if not (zlo <= z <= zhi):
                continue
            sh = ctor(1.0, float(z))
            omega = 2 * math.pi
            mine = Shaper(jnp.asarray(sh.amplitudes), jnp.asarray(sh.times))
            if family is None:
                ea, et = _norm(*_klipper.get_shaper("mzv", 1.0, float(z)))
            else:
                ex = _exact(family, z, vtol)
                if ex is None:
                    continue
                ea, et = ex
            exact = Shaper(jnp.asarray(ea), jnp.asarray(et))
            v_mine = float(jshape.residual_vibration(mine, omega, float(z)))
            v_exact = float(jshape.residual_vibration(exact, omega, float(z)))
            ins_m = float(jshape.insensitivity(mine, omega, float(z), vtol))
            ins_e = float(jshape.insensitivity(exact, omega, float(z), vtol))
            lo, hi = (float(x) for x in np.asarray(jshape.band_edges(exact, omega, float(z), vtol)))
            sel = (r >= lo) & (r <= hi)
            curve = np.asarray(jshape.sensitivity_curve(mine, omega * r[sel], float(z))) if sel.any() else np.zeros(1)
            rows.append(AuditRow(fw, name, float(z), v_mine, v_exact, float(curve.max()), ins_m, ins_e,
                                 float(sh.times[-1]), float(et[-1]), family))
        if progress:
            progress(f"audited {fw} {name}")
    return rows

"""Reference solutions for u-pw columns (REFERENCE.md D.1, D.2).

All quantities in SI units: Pa, m, s. Depth ``z`` is measured down from the drained top (z = 0) to the
impermeable base (z = H). These are host-side (numpy) references for tests and plots, not traced.
"""

from __future__ import annotations

import numpy as np

G_ACC = 9.81


def lame(E, nu):
    """Shear modulus G and Lamé λ from Young's modulus E and Poisson's ratio ν."""
    G = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return G, lam


def constrained_modulus(E, nu):
    """Oedometric (P-wave) modulus D = λ + 2G = 2G(1-ν)/(1-2ν) (Eq. 14)."""
    G, lam = lame(E, nu)
    return lam + 2.0 * G


def mixture_density(n, rho_s, rho_w):
    """ρ = n ρw + (1-n) ρs (Eq. 5)."""
    return n * rho_w + (1.0 - n) * rho_s


def p_wave_speed(E, nu, n, rho_s, rho_w, Kw):
    """Undrained u-pw compression-wave speed Vc = sqrt((D + Kw/n)/ρ) (Eq. 14), rigid grains.

    Plain arithmetic (a power, not np.sqrt), so it also takes traced jax arrays: the step's per-point α."""
    return ((constrained_modulus(E, nu) + Kw / n) / mixture_density(n, rho_s, rho_w)) ** 0.5


def consolidation_coefficient(E, nu, n, Kw, k, rho_w=1000.0, g=G_ACC):
    """Poroelastic c_v = k / (γw (m_v + n/Kw)) (REFERENCE D.1), k the hydraulic conductivity [m/s]."""
    m_v = 1.0 / constrained_modulus(E, nu)
    return k / (rho_w * g * (m_v + n / Kw))


def loading_efficiency(E, nu, n, Kw):
    """Fraction of a sudden load carried by the pore water, g_le = m_v / (m_v + n/Kw)."""
    m_v = 1.0 / constrained_modulus(E, nu)
    return m_v / (m_v + n / Kw)


def _modes(n_terms):
    return (2.0 * np.arange(n_terms) + 1.0) * np.pi / 2.0


def terzaghi_step(z, t, *, H, c_v, q0, g_le=1.0, n_terms=400):
    """Pore pressure p(z, t) for a step load q0 at t = 0 (REFERENCE D.1)."""
    z = np.asarray(z, dtype=float)[..., None]
    M = _modes(n_terms)
    Tv = c_v * t / H**2
    return g_le * q0 * np.sum(2.0 / M * np.sin(M * z / H) * np.exp(-(M**2) * Tv), axis=-1)


def terzaghi_ramp(z, t, *, H, c_v, q0, t0, g_le=1.0, n_terms=400):
    """Pore pressure p(z, t) for a load ramped linearly to q0 over t0, then held (Duhamel, D.1)."""
    z = np.asarray(z, dtype=float)[..., None]
    M = _modes(n_terms)
    amp = 2.0 * g_le * q0 * H**2 / (c_v * t0 * M**3) * np.sin(M * z / H)
    if t <= t0:
        return np.sum(amp * (1.0 - np.exp(-(M**2) * c_v * t / H**2)), axis=-1)
    decay = np.exp(-(M**2) * c_v * (t - t0) / H**2) - np.exp(-(M**2) * c_v * t / H**2)
    return np.sum(amp * decay, axis=-1)


def degree_of_consolidation(t, *, H, c_v, n_terms=400):
    """Average degree of consolidation U(T_v) for a step load."""
    M = _modes(n_terms)
    return 1.0 - np.sum(2.0 / M**2 * np.exp(-(M**2) * c_v * t / H**2))


def oscillation_measure(depth, pw, load):
    """Total variation of pw along depth in excess of a monotone profile, divided by the load.

    A monotone profile from the top value to the maximum and back down to the bottom value has total
    variation (max - top) + (max - bottom); anything above that is spurious oscillation.
    """
    order = np.argsort(depth)
    p = np.asarray(pw)[order]
    tv = np.sum(np.abs(np.diff(p)))
    monotone = (p.max() - p[0]) + (p.max() - p[-1])
    return float((tv - monotone) / abs(load))

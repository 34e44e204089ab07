"""Shared pieces of the constitutive laws: the `Material` interface, elastic constants, parameter checks
and isotropic functions of symmetric positive-definite 3×3 tensors (logarithm, power) that stay
differentiable at repeated eigenvalues.

Units: stresses and moduli in Pa, angles in degrees, strains dimensionless. Every array function accepts
any leading batch shape ``...``.
"""

from __future__ import annotations

import abc
import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..analytic import lame
from ..kernels import matmul

Tensors = Float[Array, "*batch 3 3"]
Scalars = Float[Array, "*batch"]

JACOBI_SWEEPS = 4  # cyclic Jacobi on 3×3 reaches round-off in 4 sweeps (tests/test_materials.py)


class Material(eqx.Module):
    """A constitutive law: Kirchhoff effective stress from the deformation, with per-point history."""

    # whether the law can flow plastically (εᵖ > 0): stabilization "auto" stabilizes only such regions
    plastic: ClassVar[bool] = True

    @abc.abstractmethod
    def init_history(self, n_points: int, dtype):
        """History of ``n_points`` undeformed, unstressed points (leading axis ``n_points``; ``()`` if none)."""

    @abc.abstractmethod
    def stress(self, params, F: Tensors, dF: Tensors, history):
        """``(tau, new_history, eps_p)``: Kirchhoff effective stress τ' (tension positive) at total
        deformation gradient ``F`` reached by the increment ``dF`` (F_new = dF @ F_old), the updated
        history and the equivalent plastic strain (zeros for elastic laws)."""

    def stress_h(self, params, H: Tensors, dF: Tensors, history):
        """``stress`` at F = I + H, for the displacement gradient H = F − I kept apart from I (the state
        does): a law that forms b − I and J − 1 from H itself keeps strains far below float32's resolution
        of 1 (~1e-5 on the column, whose F − I rounded to 1.2e-7 took 15 % of the load off pw near the
        drained top). This default forms F (the plastic law: its return map starts from the increment)."""
        return self.stress(params, H + identity_like(H[..., 0, 0], H.shape[-1]), dF, history)

    def plane_strain_stress_h(self, params, H, dF, history):
        """``plane_strain_stress`` at the 2×2 block F = I + H (see ``stress_h``)."""
        return self.plane_strain_stress(params, H + identity_like(H[..., 0, 0], 2), dF, history)

    def plane_strain_stress(self, params, F, dF, history):
        """``stress`` in plane strain, for the 2×2 in-plane blocks ``F``, ``dF`` (the out-of-plane stretch
        is 1): ``(τ'`` in-plane ``(..., 2, 2)``, new history, εᵖ``)``. This default embeds the blocks in
        3×3 and slices the result; a law whose in-plane block has a closed form in the 2×2 ``F`` overrides
        it (the elastic ones: at 6,400 points the 3×3 detour, with its embedding and slicing, cost XLA CPU
        ~0.02 µs per point-step)."""
        tau, history, eps_p = self.stress(params, embed3(F), embed3(dF), history)
        return tau[..., :2, :2], history, eps_p

    @abc.abstractmethod
    def validate(self, params) -> None:
        """Host-side check of the parameters the law reads; raises ValueError naming the bad one."""


class ElasticLaw(Material):
    """A hyperelastic law written in the displacement gradient H (``stress_h``), with no history: ``stress``
    of an F forms H = F − I, and the plane-strain block is ``stress_h`` of the 2×2 H itself (the closed
    forms of b − I and J − 1 hold in 2-D)."""

    plastic: ClassVar[bool] = False

    def init_history(self, n_points: int, dtype):
        return ()

    @abc.abstractmethod
    def stress_h(self, params, H: Tensors, dF: Tensors, history):
        """``(tau, history, zeros)`` at F = I + H (``Material.stress_h``)."""

    def stress(self, params, F: Tensors, dF: Tensors, history):
        return self.stress_h(params, F - identity_like(F[..., 0, 0], F.shape[-1]), dF, history)

    def plane_strain_stress_h(self, params, H: Tensors, dF: Tensors, history):
        return self.stress_h(params, H, dF, history)

    def plane_strain_stress(self, params, F: Tensors, dF: Tensors, history):
        return self.stress(params, F, dF, history)


def lame_constants(E, nu):
    """Shear modulus G, Lamé λ and bulk modulus K [Pa] from Young's modulus E [Pa] and Poisson's ratio ν."""
    G, lam = lame(E, nu)
    return G, lam, lam + 2.0 * G / 3.0


def check_range(params, name: str, low: float, high: float, *, low_closed=False, high_closed=False) -> None:
    """Raise ValueError unless every value of ``params.<name>`` lies in the stated interval."""
    if not hasattr(params, name):
        raise ValueError(f"parameter {name!r} is missing")
    value = np.asarray(getattr(params, name), dtype=float)
    above = value >= low if low_closed else value > low
    below = value <= high if high_closed else value < high
    valid = above & below & np.isfinite(value)
    if not np.all(valid):
        bad = value[~valid] if value.ndim else value
        interval = f"{'[' if low_closed else '('}{low:g}, {high:g}{']' if high_closed else ')'}"
        raise ValueError(f"parameter {name!r} = {bad} is outside its valid range {interval}")


def check_elastic(params) -> None:
    """E > 0 and −1 < ν < 0.5 (positive-definite isotropic elasticity)."""
    check_range(params, "E", 0.0, math.inf)
    check_range(params, "nu", -1.0, 0.5)


def identity_like(x: Scalars, d: int = 3) -> Tensors:
    """The d×d identity broadcast to ``x.shape + (d, d)``."""
    return jnp.broadcast_to(jnp.eye(d, dtype=x.dtype), x.shape + (d, d))


def embed3(F):
    """Plane strain: a (..., 2, 2) tensor as (..., 3, 3) with 1 in the out-of-plane slot; 3×3 passes through."""
    if F.shape[-1] == 3:
        return F
    return jnp.zeros(F.shape[:-2] + (3, 3), F.dtype).at[..., :2, :2].set(F).at[..., 2, 2].set(1.0)


def det(A: Tensors) -> Scalars:
    """Determinant of 2×2 or 3×3 matrices in closed form. For a plane-strain 2×2 block it is J."""
    if A.shape[-1] == 2:
        return A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    return det3(A)


def jacobian_minus_one(H: Tensors) -> Scalars:
    """det(I + H) − 1 in closed form from the displacement gradient H (2×2 or 3×3): tr H + the principal
    minors + det H, with no 1 − 1 cancellation (float32 keeps volumetric strains far below 1e-7)."""
    if H.shape[-1] == 2:
        return H[..., 0, 0] + H[..., 1, 1] + H[..., 0, 0] * H[..., 1, 1] - H[..., 0, 1] * H[..., 1, 0]
    minors = sum(H[..., i, i] * H[..., j, j] - H[..., i, j] * H[..., j, i] for i, j in ((0, 1), (0, 2), (1, 2)))
    return H[..., 0, 0] + H[..., 1, 1] + H[..., 2, 2] + minors + det3(H)


def left_cauchy_green_minus_identity(H: Tensors) -> Tensors:
    """b − I = F Fᵀ − I = H + Hᵀ + H Hᵀ for F = I + H, without forming F."""
    Ht = jnp.swapaxes(H, -1, -2)
    return H + Ht + matmul(H, Ht)


def det3(A: Tensors) -> Scalars:
    """Determinant of 3×3 matrices in closed form (cofactor expansion)."""
    return (
        A[..., 0, 0] * (A[..., 1, 1] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 1])
        - A[..., 0, 1] * (A[..., 1, 0] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 0])
        + A[..., 0, 2] * (A[..., 1, 0] * A[..., 2, 1] - A[..., 1, 1] * A[..., 2, 0])
    )


def safe_norm(A: Tensors) -> Scalars:
    """Frobenius norm with a zero (not NaN) derivative at A = 0."""
    n2 = jnp.sum(A * A, axis=(-2, -1))
    positive = n2 > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, n2, 1.0)), 0.0)


def _jacobi_eigh(A: Tensors, in_plane: bool = False):
    """Eigenvalues ``(..., 3)`` and eigenvectors (columns of ``(..., 3, 3)``) of symmetric 3×3 matrices by
    cyclic Jacobi rotations, written element-wise so XLA vectorizes over the batch. Exact for repeated
    eigenvalues (a zero off-diagonal entry gives the identity rotation). ``in_plane``: A13 = A23 = 0, so
    the single (1, 2) rotation is exact."""
    a = {(i, j): A[..., i, j] for i in range(3) for j in range(i, 3)}
    one, zero = jnp.ones_like(a[0, 0]), jnp.zeros_like(a[0, 0])
    q = [[one if i == j else zero for j in range(3)] for i in range(3)]
    rotations = [(0, 1)] if in_plane else [(0, 1), (0, 2), (1, 2)] * JACOBI_SWEEPS
    for p, r in rotations:
        k = 3 - p - r
        app, arr, apr = a[p, p], a[r, r], a[p, r]
        nonzero = apr != 0
        theta = (arr - app) / (2.0 * jnp.where(nonzero, apr, 1.0))
        # tan of the angle that zeroes a_pr (|θ| → ∞ overflows to t = 0, the right limit)
        t = jnp.where(theta >= 0, 1.0, -1.0) / (jnp.abs(theta) + jnp.sqrt(1.0 + theta * theta))
        t = jnp.where(nonzero, t, 0.0)
        c = jax.lax.rsqrt(1.0 + t * t)
        s = t * c
        akp, akr = a[min(k, p), max(k, p)], a[min(k, r), max(k, r)]
        a[p, p], a[r, r], a[p, r] = app - t * apr, arr + t * apr, zero
        a[min(k, p), max(k, p)], a[min(k, r), max(k, r)] = c * akp - s * akr, s * akp + c * akr
        for row in q:
            row[p], row[r] = c * row[p] - s * row[r], s * row[p] + c * row[r]
    eigenvalues = jnp.stack([a[0, 0], a[1, 1], a[2, 2]], axis=-1)
    eigenvectors = jnp.stack([jnp.stack(row, axis=-1) for row in q], axis=-2)
    return eigenvalues, eigenvectors


def _symmetrize(A: Tensors) -> Tensors:
    return 0.5 * (A + jnp.swapaxes(A, -1, -2))


def spectral_decomposition(A: Tensors, in_plane: bool = False):
    """(eigenvalues (..., 3), eigenvectors (..., 3, 3)) of the symmetric part of A: the cached input of
    `log_from_spectrum` and `power_from_spectrum`. ``in_plane``: A13 = A23 = 0 is taken as given (one exact
    rotation, ~10× cheaper than the 3-D Jacobi sweeps).

    First derivatives never pass through it (the consumers' rules ignore its tangents, and XLA drops the
    dead code). Second derivatives do: exact for distinct eigenvalues, NaN (not silently wrong) at repeated
    ones."""
    return _jacobi_eigh(_symmetrize(A), in_plane)


def _spectral_sum(Q: Tensors, values: Float[Array, "*batch 3"]) -> Tensors:
    """Σ_a values_a q_a ⊗ q_a."""
    return jnp.einsum("...ia,...a,...ja->...ij", Q, values, Q)


def _daleckii_krein(Q: Tensors, divided: Tensors, dA: Tensors) -> Tensors:
    """Fréchet derivative of an isotropic function f at A = Q Λ Qᵀ in the direction dA:
    Q (f[λ_a, λ_b] ∘ Qᵀ dA Q) Qᵀ, with ``divided`` the first divided differences of f (f' on the diagonal)."""
    dA_hat = jnp.einsum("...ia,...ij,...jb->...ab", Q, _symmetrize(dA), Q)
    return jnp.einsum("...ia,...ab,...jb->...ij", Q, divided * dA_hat, Q)


def _divided_differences(lam, values, derivative, difference) -> Tensors:
    """(..., 3, 3) first divided differences f[λ_a, λ_b] of a scalar function f from its ``values`` f(λ) and
    ``derivative`` f'(λ) (both (..., 3)): f' on the diagonal and for coincident eigenvalues, else
    ``difference(lo, f(lo), gap)`` with lo the smaller eigenvalue of the pair and gap > 0 their distance."""
    off = {}
    for a, b in ((0, 1), (0, 2), (1, 2)):
        a_lower = lam[..., a] <= lam[..., b]
        lo = jnp.where(a_lower, lam[..., a], lam[..., b])
        gap = jnp.abs(lam[..., a] - lam[..., b])
        apart = gap > 0
        value = difference(lo, jnp.where(a_lower, values[..., a], values[..., b]), jnp.where(apart, gap, 1.0))
        off[a, b] = jnp.where(apart, value, jnp.where(a_lower, derivative[..., a], derivative[..., b]))
    d = derivative
    rows = [
        [d[..., 0], off[0, 1], off[0, 2]],
        [off[0, 1], d[..., 1], off[1, 2]],
        [off[0, 2], off[1, 2], d[..., 2]],
    ]
    return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)


@jax.custom_jvp
def log_from_spectrum(A: Tensors, lam, Q) -> Tensors:
    """ln A = Σ ln(λ_a) q_a ⊗ q_a for symmetric positive-definite A with (lam, Q) its
    `spectral_decomposition` (their tangents are ignored: the first derivative is taken through A alone).

    The derivative never involves eigenvector derivatives (Daleckii–Krein with divided differences in
    log1p form), so it is exact and finite at repeated eigenvalues, including A = I."""
    return _spectral_sum(Q, jnp.log(lam))


@log_from_spectrum.defjvp
def _log_jvp(primals, tangents):
    (_A, lam, Q), (dA, _, _) = primals, tangents
    log = jnp.log(lam)
    # (ln a − ln b)/(a − b) = ln(1 + gap/lo)/gap: no cancellation however close a and b are
    divided = _divided_differences(lam, log, 1.0 / lam, lambda lo, _, gap: jnp.log1p(gap / lo) / gap)
    return _spectral_sum(Q, log), _daleckii_krein(Q, divided, dA)


@jax.custom_jvp
def power_from_spectrum(A: Tensors, r: Scalars, lam, Q) -> Tensors:
    """A^r = Σ λ_a^r q_a ⊗ q_a for symmetric positive-definite A, exponents r (shape of the batch) and
    (lam, Q) the `spectral_decomposition` of A. Differentiable in A and r with the safety of
    `log_from_spectrum` (divided differences in expm1/log1p form)."""
    return _spectral_sum(Q, jnp.exp(r[..., None] * jnp.log(lam)))


@power_from_spectrum.defjvp
def _power_jvp(primals, tangents):
    (_A, r, lam, Q), (dA, dr, _, _) = primals, tangents
    log = jnp.log(lam)
    powered = jnp.exp(r[..., None] * log)

    def difference(lo, lo_powered, gap):  # (a^r − b^r)/(a − b) = b^r expm1(r ln(1 + gap/b))/gap, b = lo
        return lo_powered * jnp.expm1(r * jnp.log1p(gap / lo)) / gap

    divided = _divided_differences(lam, powered, r[..., None] * powered / lam, difference)
    tangent = _daleckii_krein(Q, divided, dA) + dr[..., None, None] * _spectral_sum(Q, powered * log)
    return _spectral_sum(Q, powered), tangent


def log_spd(A: Tensors, in_plane: bool = False) -> Tensors:
    """Matrix logarithm of symmetric positive-definite 3×3 tensors, safely differentiable."""
    return log_from_spectrum(A, *spectral_decomposition(A, in_plane))


def power_spd(A: Tensors, r: Scalars, in_plane: bool = False) -> Tensors:
    """A^r of symmetric positive-definite 3×3 tensors, safely differentiable in A and r."""
    return power_from_spectrum(A, r, *spectral_decomposition(A, in_plane))

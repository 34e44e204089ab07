"""Ehlers–Eipper compaction law for the solid skeleton (the consolidation column, Navas et al. 2023 Eq. 15).

τ' = G (b − I) + λ n0² (J/n0 − J/(J − 1 + n0)) I, with n0 the initial porosity. The volumetric term
goes to −∞ at the compaction point J → 1 − n0, where all pores are closed.

Beyond that point the law has no meaning. So that J ≤ 1 − n0 never yields silent garbage, the pore-closure
term 1/(J − 1 + n0) is continued below a gap of `COMPACTION_GUARD` by its tangent line: the stress stays
finite, continuous, monotone in J and hugely compressive (about −λ n0²(1 − n0)/COMPACTION_GUARD). The
solver detects J ≤ 1 − n0 separately and reports it as an instability.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._common import (
    ElasticLaw,
    Scalars,
    Tensors,
    check_elastic,
    check_range,
    identity_like,
    jacobian_minus_one,
    lame_constants,
    left_cauchy_green_minus_identity,
)

COMPACTION_GUARD = 1e-9  # gap J − (1 − n0) below which 1/gap is linearly continued


def _closure_difference(e: Scalars, n0) -> Scalars:
    """1/n0 − 1/gap for the pore gap = J − 1 + n0 = e + n0: e/(n0 gap) for gap ≥ COMPACTION_GUARD (no
    cancellation at small e), with 1/gap continued by its tangent line below (finite, finite derivative)."""
    gap = e + n0
    above = gap > COMPACTION_GUARD
    safe = jnp.where(above, gap, COMPACTION_GUARD)
    tangent = (2.0 * COMPACTION_GUARD - gap) / COMPACTION_GUARD**2
    return jnp.where(above, e / (n0 * safe), 1.0 / n0 - tangent)


def kirchhoff_stress_h(H: Tensors, G, lam, n0) -> Tensors:
    """Kirchhoff effective stress τ' [Pa] (Eq. 15) at F = I + H, for shear modulus G, Lamé λ [Pa] and
    initial porosity n0, formed from the displacement gradient H (b − I and e = J − 1 without 1 − 1).

    ``H`` is (..., 3, 3), or a plane-strain (..., 2, 2) block, for which b and J are those of the 3×3
    embedding restricted to the plane, and so is τ'."""
    e = jacobian_minus_one(H)
    eye = identity_like(e, H.shape[-1])
    # J/n0 − J/(J − 1 + n0) = e/n0 + (1 − n0)(1/n0 − 1/(e + n0)), e = J − 1
    volumetric = lam * n0**2 * (e / n0 + (1.0 - n0) * _closure_difference(e, n0))  # Eq. 15
    return G * left_cauchy_green_minus_identity(H) + volumetric[..., None, None] * eye


def kirchhoff_stress(F: Tensors, G, lam, n0) -> Tensors:
    """``kirchhoff_stress_h`` at the deformation gradient ``F`` (H = F − I)."""
    return kirchhoff_stress_h(F - identity_like(F[..., 0, 0], F.shape[-1]), G, lam, n0)


def validate(params) -> None:
    """E > 0, −1 < ν < 0.5, 0 < n0 < 1."""
    check_elastic(params)
    check_range(params, "n0", 0.0, 1.0)


class EhlersEipper(ElasticLaw):
    """Hyperelastic Ehlers–Eipper law with a compaction point; no history."""

    def stress_h(self, params, H: Tensors, dF: Tensors, history) -> tuple[Tensors, tuple, Scalars]:
        G, lam, _ = lame_constants(params.E, params.nu)
        tau = kirchhoff_stress_h(H, G, lam, params.n0)
        return tau, history, jnp.zeros(H.shape[:-2], tau.dtype)

    def validate(self, params) -> None:
        validate(params)

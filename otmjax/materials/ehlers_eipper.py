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
    Material,
    Scalars,
    Tensors,
    check_elastic,
    check_range,
    det,
    identity_like,
    lame_constants,
    matmul,
)

COMPACTION_GUARD = 1e-9  # gap J − (1 − n0) below which 1/gap is linearly continued


def _pore_closure(gap: Scalars) -> Scalars:
    """1/gap for gap ≥ COMPACTION_GUARD, its tangent line below (finite, with finite derivative)."""
    above = gap > COMPACTION_GUARD
    safe = jnp.where(above, gap, COMPACTION_GUARD)
    return jnp.where(above, 1.0 / safe, (2.0 * COMPACTION_GUARD - gap) / COMPACTION_GUARD**2)


def kirchhoff_stress(F: Tensors, G, lam, n0) -> Tensors:
    """Kirchhoff effective stress τ' [Pa] (Eq. 15) for shear modulus G, Lamé λ [Pa] and initial porosity n0.

    ``F`` is (..., 3, 3), or a plane-strain (..., 2, 2) block, for which b and J are those of the 3×3
    ``embed3(F)`` restricted to the plane, and so is τ'."""
    b = matmul(F, jnp.swapaxes(F, -1, -2))
    J = det(F)
    eye = identity_like(J, F.shape[-1])
    # J/(J − 1 + n0) = 1 + (1 − n0)/(J − 1 + n0)
    volumetric = lam * n0**2 * (J / n0 - 1.0 - (1.0 - n0) * _pore_closure(J - 1.0 + n0))  # Eq. 15
    return G * (b - eye) + volumetric[..., None, None] * eye


def validate(params) -> None:
    """E > 0, −1 < ν < 0.5, 0 < n0 < 1."""
    check_elastic(params)
    check_range(params, "n0", 0.0, 1.0)


class EhlersEipper(Material):
    """Hyperelastic Ehlers–Eipper law with a compaction point; no history."""

    def init_history(self, n_points: int, dtype):
        return ()

    def stress(self, params, F: Tensors, dF: Tensors, history) -> tuple[Tensors, tuple, Scalars]:
        G, lam, _ = lame_constants(params.E, params.nu)
        tau = kirchhoff_stress(F, G, lam, params.n0)
        return tau, history, jnp.zeros(F.shape[:-2], tau.dtype)

    def plane_strain_stress(self, params, F: Tensors, dF: Tensors, history):
        return self.stress(params, F, dF, history)  # kirchhoff_stress of a 2×2 F is the in-plane block

    def validate(self, params) -> None:
        validate(params)

"""Compressible neo-Hookean solid skeleton (the footing of Navas et al. 2023, §5.2).

τ' = G (b − I) + λ ln J I, with b = F Fᵀ and J = det F: the standard compressible form, stress-free at
F = I and equal to isotropic Hooke λ tr ε I + 2G ε to first order. J ≤ 0 gives NaN (ln J); the solver
stops a run at J ≤ 0 before that matters.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._common import (
    ElasticLaw,
    Scalars,
    Tensors,
    check_elastic,
    identity_like,
    jacobian_minus_one,
    lame_constants,
    left_cauchy_green_minus_identity,
)


def kirchhoff_stress_h(H: Tensors, G, lam) -> Tensors:
    """Kirchhoff effective stress τ' [Pa] at F = I + H for shear modulus G and Lamé λ [Pa], formed from the
    displacement gradient H (b − I and ln J = log1p(J − 1) without 1 − 1).

    ``H`` is (..., 3, 3), or a plane-strain (..., 2, 2) block, for which b and J are those of the 3×3
    embedding restricted to the plane, and so is τ'."""
    e = jacobian_minus_one(H)
    eye = identity_like(e, H.shape[-1])
    return G * left_cauchy_green_minus_identity(H) + (lam * jnp.log1p(e))[..., None, None] * eye


def kirchhoff_stress(F: Tensors, G, lam) -> Tensors:
    """``kirchhoff_stress_h`` at the deformation gradient ``F`` (H = F − I)."""
    return kirchhoff_stress_h(F - identity_like(F[..., 0, 0], F.shape[-1]), G, lam)


def validate(params) -> None:
    """E > 0, −1 < ν < 0.5."""
    check_elastic(params)


class NeoHookean(ElasticLaw):
    """Hyperelastic neo-Hookean law; no history."""

    def stress_h(self, params, H: Tensors, dF: Tensors, history) -> tuple[Tensors, tuple, Scalars]:
        G, lam, _ = lame_constants(params.E, params.nu)
        tau = kirchhoff_stress_h(H, G, lam)
        return tau, history, jnp.zeros(H.shape[:-2], tau.dtype)

    def validate(self, params) -> None:
        validate(params)

"""Compressible neo-Hookean solid skeleton (the footing of Navas et al. 2023, §5.2).

τ' = G (b − I) + λ ln J I, with b = F Fᵀ and J = det F: the standard compressible form, stress-free at
F = I and equal to isotropic Hooke λ tr ε I + 2G ε to first order. J ≤ 0 gives NaN (ln J); the solver
stops a run at J ≤ 0 before that matters.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._common import Material, Scalars, Tensors, check_elastic, det, identity_like, lame_constants, matmul


def kirchhoff_stress(F: Tensors, G, lam) -> Tensors:
    """Kirchhoff effective stress τ' [Pa] of deformation gradients ``F`` for shear modulus G and Lamé λ [Pa].

    ``F`` is (..., 3, 3), or a plane-strain (..., 2, 2) block, for which b and J are those of the 3×3
    ``embed3(F)`` restricted to the plane, and so is τ'."""
    b = matmul(F, jnp.swapaxes(F, -1, -2))
    J = det(F)
    eye = identity_like(J, F.shape[-1])
    return G * (b - eye) + (lam * jnp.log(J))[..., None, None] * eye


def validate(params) -> None:
    """E > 0, −1 < ν < 0.5."""
    check_elastic(params)


class NeoHookean(Material):
    """Hyperelastic neo-Hookean law; no history."""

    def init_history(self, n_points: int, dtype):
        return ()

    def stress(self, params, F: Tensors, dF: Tensors, history) -> tuple[Tensors, tuple, Scalars]:
        G, lam, _ = lame_constants(params.E, params.nu)
        tau = kirchhoff_stress(F, G, lam)
        return tau, history, jnp.zeros(F.shape[:-2], tau.dtype)

    def plane_strain_stress(self, params, F: Tensors, dF: Tensors, history):
        return self.stress(params, F, dF, history)  # kirchhoff_stress of a 2×2 F is the in-plane block

    def validate(self, params) -> None:
        validate(params)

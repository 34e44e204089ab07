"""Stability harness: spectral radius of the linearized explicit step (REFERENCE.md E.4).

The step is a map of the evolving state z = (u, v, ü, ü_pw, pw, ṗw, x_p, F - I) of a small column, with the shape
functions and stress recomputed from positions and F so that they are functions of z. ``jax.jacfwd``
of that map at rest gives the amplification matrix; its largest eigenvalue modulus (numpy) is the
spectral radius ρ: ρ > 1 means some mode grows every step, whatever the load.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from . import integrators as _integrators
from . import regions
from . import stabilization as _stabilization
from .kinematics import (
    XI_COLD_SWEEPS,
    consistent,
    effective_stress,
    node_table,
    porous_state,
    shape_functions,
)
from .momentum import lumped_matrices
from .params import Params
from .scene import Scene
from .step import build_model, rest_state
from .timestep import choose_time_step, critical_time_step

_EVOLVING = ("u", "v", "a", "a_pw", "pw", "pw_rate", "xp", "H")


def step_jacobian(scene: Scene, params: Params, *, integrator="leapfrog", stabilization="none", cfl=0.5, dt=None):
    """The amplification matrix d z_{k+1} / d z_k of one step at rest, dt = cfl × h_min/Vc (or ``dt``).

    The adaptive stabilization is linearized fully on (W = 1): at rest its weight is 0, and its stable
    window is that of the operator it scales (likewise the local one's per-region weights).
    """
    return _linearized(scene, params, integrator, stabilization, cfl, dt)[0]


def simulate_time_step(scene: Scene, params: Params, *, stabilization="none", dt_factor=0.8) -> float:
    """The time step ``simulate`` chooses by default: ``dt_factor`` × the smaller of the CFL and the
    pore-pressure diffusion bounds (the latter includes the stabilization's α-Laplacian)."""
    model = build_model(scene, params, _stabilization.get(stabilization, scene).fully_on())
    return choose_time_step(model, params, rest_state(model, params), None, dt_factor)[0]


def _linearized(scene, params, integrator, stabilization, cfl, dt=None):
    """(amplification matrix, dt, unravel of z, model, state at rest)."""
    integ = _integrators.get(integrator)
    model = build_model(scene, params, _stabilization.get(stabilization, scene, integ).fully_on())
    s0 = rest_state(model, params)
    dt = cfl * critical_time_step(scene, params) if dt is None else float(dt)
    z0, unravel = ravel_pytree({k: getattr(s0, k) for k in _EVOLVING})
    X = jnp.asarray(scene.nodes, z0.dtype)

    def as_state(z):
        f = unravel(z)
        x = X + f["u"]
        _, _, shape, _ = shape_functions(model, params, f["xp"], x, s0.lam, s0.nbr, s0.mask, search=False)
        F = f["H"] + jnp.eye(scene.dim, dtype=f["H"].dtype)
        J, volume, n, rho = porous_state(scene, params, f["H"], z0.dtype)  # the step's own steps 2-4
        dN, _ = consistent(model, shape.N, shape.dN, s0.nbr, volume, s0.xi, XI_COLD_SWEEPS)
        table, _ = node_table(model, shape.N, dN, s0.nbr, s0.mask)
        s = s0.__class__(**{
            **{k: getattr(s0, k) for k in s0.__dataclass_fields__},
            **f, "x": x, "N": shape.N, "dN": dN, "by_node": table, "J": J, "n": n, "rho": rho, "volume": volume})
        mass, storage = lumped_matrices(model.stencil(s), regions.point_params(scene, params), rho, n, volume)
        tau, _, _ = regions.stress(scene, params, f["H"], F, s0.history, effective_stress)
        return eqx.tree_at(lambda t: (t.mass, t.storage, t.sigma), s, (mass, storage, tau / J[:, None, None]))

    def flat_step(z):
        s1 = integ.step(model, params, as_state(z), dt)
        return ravel_pytree({k: getattr(s1, k) for k in _EVOLVING})[0]

    return np.asarray(jax.jacfwd(flat_step)(z0)), dt, unravel, model, s0


def spectral_radius(scene: Scene, params: Params, *, integrator="leapfrog", stabilization="none", cfl=0.5, dt=None):
    """Largest |eigenvalue| of the linearized step (see ``step_jacobian``)."""
    jac = step_jacobian(scene, params, integrator=integrator, stabilization=stabilization, cfl=cfl, dt=dt)
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


class Mode(NamedTuple):
    """One eigenmode of the linearized step (``modes``). Shapes are real, phase-aligned on their largest
    entry and scaled so that max |u| or max |pw| (whichever the mode lives in, relative to the scene's
    scales) is 1."""

    eigenvalue: complex
    modulus: float  # |λ|: > 1 grows every step, 1 undamped, < 1 damped
    frequency: float  # Hz: |arg λ| / (2π dt)
    decay_rate: float  # 1/s: -ln|λ| / dt (negative: the growth rate)
    kind: str  # "growing" | "undamped" | "damped"
    u: np.ndarray  # (Nn, d) nodal displacement of the shape
    pw: np.ndarray  # (Nn,) nodal pw coefficients of the shape
    pw_points: np.ndarray  # (P,) the pw field Σ N pw at the material points (what the physics sees)
    centre: np.ndarray  # (d,) where the mode lives: centroid of its pw field² (u² for a dry one) over the points
    pw_share: float  # fraction of the shape's scaled norm in pw (1: a pure pressure mode, 0: skeleton only)


def modes(scene: Scene, params: Params, *, integrator="leapfrog", stabilization="none", cfl=0.5, dt=None,
          count: int = 10, tol: float = 1e-9, min_frequency: float = 0.0):
    """The least damped eigenmodes of the linearized step (``step_jacobian``): the ``count`` with the
    largest |λ| (ties: higher frequency first) among those that move the soil or its pore water, each with
    its shape, frequency and where it lives (``Mode``). ``kind`` is "growing" for |λ| > 1 + ``tol``,
    "undamped" within ``tol`` of 1, else "damped". Left out: modes below ``min_frequency`` [Hz] and those
    living only in the step's auxiliary state (the points' positions and F, which follow u, and the stored
    accelerations). A dense eigensolve: for scenes of up to a few hundred nodes.

    u and pw are compared as strains: u / h_min against pw / Q (Q = Kw/n0, the water's modulus).
    """
    jac, dt, unravel, _, s0 = _linearized(scene, params, integrator, stabilization, cfl, dt)
    lam, vec = np.linalg.eig(jac)
    h = float(np.min(scene.point_spacing))
    q = float(params.Kw / params.n0)
    N, nbr = np.asarray(s0.N), np.asarray(s0.nbr)  # Σ N f at the points, in numpy: one per mode

    def at_points(f):
        return np.einsum("pk,pk...->p...", N, f[nbr])

    points = np.asarray(s0.xp)
    # each part of z in strain units: a mode is the soil's or the water's if u, v, pw, ṗw carry it
    scales = {"u": h, "v": h / dt, "a": h / dt**2, "a_pw": h / dt**2, "pw": q, "pw_rate": q / dt, "xp": h, "H": 1.0}
    out = []
    unravel_np = jax.jit(unravel)
    for i in sorted(range(len(lam)), key=lambda i: (-round(abs(lam[i]), 12), -abs(np.angle(lam[i])))):
        f = {k: np.asarray(x) for k, x in unravel_np(jnp.asarray(vec[:, i])).items()}
        size = {k: np.abs(np.asarray(x)).max() / scales[k] for k, x in f.items()}
        freq = float(abs(np.angle(lam[i])) / (2 * np.pi * dt))
        if lam[i].imag < 0 and np.any(np.isclose(lam, np.conj(lam[i]), rtol=0, atol=1e-12)):
            continue  # its conjugate twin is the same real mode
        if max(size[k] for k in ("u", "v", "pw", "pw_rate")) < 1e-6 * max(size.values()) or freq < min_frequency:
            continue
        u, pw = np.asarray(f["u"]) / h, np.asarray(f["pw"]) / q
        lives_in_pw = np.abs(pw).max() >= np.abs(u).max()
        ref = pw if lives_in_pw else u.ravel()
        phase = np.exp(-1j * np.angle(ref.flat[np.argmax(np.abs(ref))]))
        u, pw = np.real(u * phase), np.real(pw * phase)
        scale = max(np.abs(u).max(), np.abs(pw).max(), np.finfo(float).tiny)
        u, pw = u / scale, pw / scale
        field = at_points(pw)
        weight = field**2 if lives_in_pw else (at_points(u) ** 2).sum(-1)
        centre = (weight[:, None] * points).sum(0) / max(weight.sum(), 1e-300)
        share = float(np.sum(pw**2) / max(np.sum(pw**2) + np.sum(u**2), np.finfo(float).tiny))
        mod = float(abs(lam[i]))
        kind = "growing" if mod > 1 + tol else ("undamped" if mod >= 1 - tol else "damped")
        out.append(Mode(complex(lam[i]), mod, freq, float(-np.log(mod) / dt) if mod > 0 else np.inf, kind, u * h, pw * q, field * q,
                        centre, share))
        if len(out) == count:
            break
    return out

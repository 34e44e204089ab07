"""Stabilizations of the pressure equation as strategies (paper §4, REFERENCE.md E.4).

Each strategy changes two coefficients of the discrete mass balance, with α = τ0 h/(ρ Vc) (Eq. 29):

    S_a dpw_a/dt = Σ_P V_P [ -N_a div v + N_a (κρw + s_acc·αρ) div ü
                             + [αρ div ü_p] + ∇N_a · ( κ(-∇pw + ρw g) - s_lap·α ∇pw ) ]

``s_lap`` and ``s_acc`` are static signs, so terms a strategy does not use are not traced.

- ``none``: no added terms.
- ``dme``: Eqs. (30)-(33) exactly as printed, κ → κ - α on the Laplacian and κρw → κρw - αρ on div ü.
  In the continuum the two cancel; discretely it is "wide minus compact" Laplacian: anti-diffusive.
- ``stable-pairing``: E.4 item 2, -αρ div ü as printed with +α on the Laplacian. Stable in the undrained
  limit, but acts as extra permeability O(α) in any consolidating flow (E.4 item 3).
- ``projection`` (ours): "compact minus wide". The compact Laplacian +α∇²pw (as in the stable pairing)
  minus the same Laplacian taken through the lumped momentum operator: +αρ div ü_p, where ü_p =
  Ms⁻¹ Σ V pw ∇N is only the pore-pressure part of the nodal acceleration (zero on fixed components,
  like the acceleration itself). For a smooth pw, ρ ü_p ≈ -∇pw, so the two cancel whatever the drainage
  regime: no undrained assumption, no extra permeability in consolidation. Checkerboard modes, which the
  lumped (wide) gradient averages out, see only the compact term and are damped. Using the whole ü
  instead (the DME) would leave div div σ' - ρ div ü behind, which is zero only when undrained.
  Measured (REFERENCE E.4 item 7 set-up): early oscillation cut 6.5× at τ0 = 0.5, CFL 0.8.
- ``adaptive`` (ours; the default until session 20, when ``auto`` replaced it): the projection with α scaled by one global weight
  W = tanh(K / (q0 U_w)) ∈ [0, 1), K = ½ Σ M v² the kinetic energy and U_w = ½ Σ S pw² the energy stored
  in the compressed pore water (``dynamic_weight``). W ≈ 1 while the response is wave-dominated (K ~ U_w:
  the undrained regime whose spurious pressure modes the stabilization exists to damp) and W → 0 as it
  becomes quasi-static consolidation (K ≪ U_w), where Darcy flow governs and the α-terms only bias.
  Why: in a drained boundary layer thinner than ~2 h the compact-minus-wide difference (~α h² ∇⁴pw) is
  not small, and with α ≈ 22 τ0 κ (Table 1) it outweighs Darcy flow there: the always-on projection
  pushes pore pressure from the first node below the drained top to the next (6.2 % late overshoot on
  the paper's column). W is *global*, a scalar in front of a stable operator, so the stable τ0 window is
  that of the projection (the harness linearizes with W = 1). Tried and rejected: a per-point weight
  (unstable: the wide term is not symmetric when α jumps between points) and a nodal-extremum sensor
  (LME stencils tie within a row, so it only saw cross-row asymmetry).
- ``local`` (ours): the adaptive projection in local form (``local_flux``): a flux that penalizes the
  pw gradient's deviation from its average over each node's support, weighted per node. It dissipates
  for any weights (symmetric, negative semi-definite: ``tests/test_stabilization.py``), so the adaptive W
  is one per region (``region_weights``; a scene without regions gets the global W) and the τ0 window at
  CFL 0.8 is τ0 ≤ 1 instead of 0.5 (beyond, the α-Laplacian's diffusion bound limits dt, and at the dt
  ``simulate`` chooses it is stable up to τ0 = 8, the largest tried). It reads pw only, not ü. On one
  region it gives the adaptive one's numbers (column, vertical cut: within 10 % of its field error) for
  two more passes over the stencil (+5 % per step re-mapped, +25 % without, measured at 6,400 points).
- ``plastic``: ``local`` with α zero at the points of elastic regions (``plastic_mask``).
- ``auto`` (the default; ``choose``): a strategy per scene, region and integrator, said in ``info``. With the
  leapfrog, the local projection in the regions that need it: those with a plastic law (``plastic``) and
  those whose layout fails the numerical inf-sup test (``otmjax.infsup``: a pressure field at the points that
  the skeleton hardly feels, median patch λ < 0.6; ``regions_on``), ``none`` where no region does; with the
  predictor-corrector, ``stable-pairing``. Why: judged in the field (pw at the points) against refined runs
  (benchmarks/stabilization_study.py), every stabilization is *less* accurate than none on the paper's
  column (max error 0.090 vs 0.043 Pa at 0.05 s, 2.27 vs 1.42 at 0.5 s, against h/4) and on the strip
  footing's box layout, and the leapfrog is stable without one; on the vertical cut (Drucker-Prager, ψ = 0,
  undrained) the unstabilized field is rough (14.5 kPa mean deviation at 5 s, against 0.47 with ``local``)
  and does not converge. On a triangle mesh of the footing (one point per triangle) the unstabilized field
  is wrong at the points themselves (probe A 1.979 MPa read from them against the box's 2.276): the layout
  is inf-sup unstable (min λ 5.5e-4 at 0.25 m, falling as h²; the box 0.96 at every h), and ``auto`` now
  stabilizes it (2.291 MPa as the field, 2.303 from the points, session 18). The elastic cut with 2 × 2
  points per cell, measured rough (1.9 % of its peak), fails the test too (3.5e-2). What it costs: the
  layout's state at rest (``step.rest_state``, the compilation simulate then reuses when the scene's params
  have the default's structure) and the patches: a first run in a fresh process, alternated with none, of
  the consolidation column 17.8 / 15.8 s against 16.2 / 14.5 s, of the two-layer column (layered params: the
  state compiled twice) 20.7 / 24.0 s against 19.6 / 20.1 s; the verdict is kept by layout; 0.1-6 s of patch
  eigenproblems on the larger scenes (measured). The default since session 20, with the probes reading the
  material points (``Scene.probe_reading = "points"``, the default too): unstabilized, the equal-order mode,
  zero at the points of a structured layout, shows between them, where the LME coefficients carry it (the
  column at the node depths against h/4, read as the field: 0.31 / 2.0 Pa max at 0.05 / 0.5 s; the box
  footing's probe A 1.067 MPa against 2.257), and read from the points it does not (0.041 / 0.39 Pa, 2.276
  MPa; ``adaptive`` read as the field, the old default: 0.20 / 0.91 Pa, 2.284 MPa). What that costs, measured:
  one node below a drained top while it consolidates the points' quadratic fit reads 1.1-1.3 % of the load
  off (the two-layer column at 1-2 s; ``adaptive`` read as the field 0.66-0.75 %), and the triangle mesh's
  probe A 2.303 MPa against ``adaptive``'s 2.283 (the box's h/4: 2.257).
- ``local-linear`` (ours, for comparison): ``local`` with the gradient projected on linear fields per
  support (``linear_local_flux``) instead of constants: zero on any quadratic pw, at boundaries too, so a
  drained boundary layer of thickness ~h is pushed 10× less; still dissipative for any weights and still
  damping the row-by-row mode (0.27 of the operator's norm against 0.73). On the paper's column at the
  points (against h/4 and h/2 read through their LME fields, ``stabilization_study --only column``) it lies
  between: max 0.065 / 1.65 / 5.00 Pa at 0.05 / 0.5 / 2 s (none 0.043 / 1.42 / 4.85, local 0.090 / 2.34 /
  5.73); it does not make the stabilized field as accurate as the unstabilized one. 20 node sums and
  interpolations a step against local's 7.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import kernels, regions
from .analytic import p_wave_speed


class Stabilization(eqx.Module):
    """Static description of the added pressure terms (see module docstring)."""

    name: str = eqx.field(static=True)
    lap_sign: int = eqx.field(static=True)  # coefficient of -α∇pw in the flux
    acc_sign: int = eqx.field(static=True)  # coefficient of αρ div ü in the source
    projection: bool = eqx.field(static=True)  # add +αρ div(pressure part of ü) to the source
    # > 0: scale α by dynamic_weight(..., q0=sensor_q0) (the adaptive strategy); 0: α always fully on
    sensor_q0: float = eqx.field(static=True, default=0.0)
    # the projection in local form (``local_flux``): pressure only, dissipative for any nodal weights, so
    # the adaptive weight may be one per region (``region_weights``) instead of one for the scene
    local: bool = eqx.field(static=True, default=False)
    # (local form) α only at the points of plastic laws' regions (``plastic_mask``)
    plastic_only: bool = eqx.field(static=True, default=False)
    # (local form) the gradient projected on linear fields per support, not on constants (``linear_local_flux``)
    linear: bool = eqx.field(static=True, default=False)
    # (local form) α only at the points of these regions (indices into ``Scene.regions``; 0 for a scene
    # without regions): where ``choose`` found spurious pressure modes or a plastic law
    regions_on: tuple = eqx.field(static=True, default=(), converter=lambda r: tuple(sorted(int(i) for i in r)))

    @property
    def uses_alpha(self) -> bool:
        return bool(self.lap_sign or self.acc_sign or self.projection or self.local)

    def fully_on(self) -> Stabilization:
        """The same terms with W = 1: the linear operator whose stability bounds the adaptive ones."""
        return Stabilization(self.name, self.lap_sign, self.acc_sign, self.projection, local=self.local,
                             linear=self.linear)

    def extra_divergences(self, model, s, pw, a_pw) -> tuple:
        """Nodal vector fields whose divergence at the points the strategy's source needs (the projection's
        wide gradient), taken in the mass balance's pass over the stencil."""
        return (wide_gradient(model, s, pw, a_pw),) if self.uses_alpha and self.projection else ()

    def add_terms(self, model, params, s, v, pw, grad_pw, div_extra, c_acc, flux, density):
        """The mass balance's (c_ü, q, source density) with this strategy's terms added (module docstring);
        ``params`` per point, ``div_extra`` the divergences of ``extra_divergences``."""
        if not self.uses_alpha:
            return c_acc, flux, density
        alpha = dme_alpha(params, s, jnp.asarray(model.scene.point_spacing, pw.dtype))
        if self.local:
            if self.plastic_only:
                alpha = alpha * jnp.asarray(plastic_mask(model.scene), alpha.dtype)
            if self.regions_on:
                alpha = alpha * jnp.asarray(region_mask(model.scene, self.regions_on), alpha.dtype)
            weights = region_weights(model, s, v, pw, self.sensor_q0) if self.sensor_q0 else 1.0
            if self.linear:
                return c_acc, flux + linear_local_flux(model.stencil(s), s.volume, alpha, grad_pw, s.xp, weights), density
            return c_acc, flux + local_flux(model.stencil(s), s.volume, alpha, grad_pw, weights), density
        if self.sensor_q0:
            alpha = alpha * dynamic_weight(s.mass, v, s.storage, pw, self.sensor_q0)
        if self.acc_sign:
            c_acc = c_acc + self.acc_sign * alpha * s.rho
        if self.lap_sign:
            flux = flux - self.lap_sign * alpha[:, None] * grad_pw
        if self.projection:
            density = density + alpha * s.rho * div_extra[0]
        return c_acc, flux, density

    def laplacian_coefficient(self, model, params, s):
        """The α of the compact Laplacian the strategy adds to Darcy's κ (for the diffusion time step), else 0."""
        if self.lap_sign > 0 or self.local:
            return dme_alpha(params, s, jnp.asarray(model.scene.point_spacing, s.pw.dtype))
        return 0.0


NONE = Stabilization("none", 0, 0, False)
DME = Stabilization("dme", -1, -1, False)
STABLE_PAIRING = Stabilization("stable-pairing", +1, -1, False)
PROJECTION = Stabilization("projection", +1, 0, True)
# q0 = 0.01: α is fully on while K > ~0.03 U_w. Measured on the paper's column (benchmarks/column_study.py
# adaptive): during the waves of the first second K/U_w ~ 0.1-1 (W = 1); at 2 s 8e-4, at 7.5 s 6e-5.
ADAPTIVE = Stabilization("adaptive", +1, 0, True, sensor_q0=0.01)

# the adaptive projection in local form, its weight W per region (a scene without regions: one W)
LOCAL = Stabilization("local", 0, 0, False, sensor_q0=0.01, local=True)

# the local one in the regions of plastic laws only: what ``auto`` gives a scene with a plastic
# law (module docstring). From the start, not from the onset of plastic flow: the vertical cut is rough while
# still elastic (mean deviation 1.9-2.4 kPa at 0.05-0.1 s unstabilized, 0.4-0.7 kPa stabilized); an onset at a
# region-mean εᵖ of 1e-4 left 0.76 kPa at 0.25 s, against 0.60 from the start (measured, 12 x 12 cells).
PLASTIC = Stabilization("plastic", 0, 0, False, sensor_q0=0.01, local=True, plastic_only=True)

# the local one projecting the gradient on linear fields per support: zero on quadratic pw, boundaries included
LOCAL_LINEAR = Stabilization("local-linear", 0, 0, False, sensor_q0=0.01, local=True, linear=True)

STABILIZATIONS = {s.name: s for s in (NONE, DME, STABLE_PAIRING, PROJECTION, ADAPTIVE, LOCAL, PLASTIC, LOCAL_LINEAR)}
AUTO = "auto"
DEFAULT = AUTO  # simulate's, make_step's and the CLI's


def choose(scene, integrator="leapfrog") -> tuple[Stabilization, str]:
    """The strategy ``auto`` gives ``scene`` run by ``integrator`` (a name or an integrator), and why."""
    name = integrator if isinstance(integrator, str) else integrator.name
    if name != "leapfrog":
        # unstabilized its undamped pressure mode grows (E.4 item 1); with adaptive or projection the paper's
        # column diverges at CFL 0.8 (0.012 s); the stable pairing completes it, with its bias (E.4 item 3)
        return STABLE_PAIRING, (f"stable-pairing: the {name} integrator diverges unstabilized and with the "
                                "projections (REFERENCE E.4 items 1-3; it acts as extra permeability: prefer the leapfrog)")
    from . import infsup

    laws = _laws(scene)
    plastic = {i for i, law in enumerate(laws) if law.plastic}
    try:
        layout = infsup.region_inf_sup(scene)  # (median, min) patch λ per region
    except Exception as err:  # noqa: BLE001 (a layout the test cannot take: say so, keep the law's rule)
        layout = [(np.inf, np.inf)] * len(laws)
        failed = f" (the layout's inf-sup test could not be taken: {type(err).__name__}: {err})"
    else:
        failed = ""
    weak = {i for i, (median, _) in enumerate(layout) if median < infsup.THRESHOLD}
    names = scene.regions or ("the scene",)
    test = "; ".join(f"{names[i]} {m:.2g}" for i, (m, _) in enumerate(layout))
    if not plastic and not weak:
        return NONE, ("none: no plastic law, and the layout passes the inf-sup test (median patch λ "
                      f"{test}, ≥ {infsup.THRESHOLD}: no spurious pressure mode at the points); with the leapfrog an "
                      "elastic scene's field is stable and more accurate unstabilized (benchmarks/stabilization_study.py)"
                      + failed)
    kinds = sorted({type(laws[i]).__name__ for i in plastic})
    plastic_why = (f"isochoric plastic flow in {', '.join(kinds)} soil roughens the pressure field" if plastic else "")
    if weak <= plastic:
        where = "its regions of " if len(laws) > 1 and len(plastic) < len(laws) else ""
        return PLASTIC, (f"plastic: local projection in {where}{', '.join(kinds)} soil (with isochoric plastic flow the "
                         "pressure field is rough unstabilized)" + failed)
    on = tuple(sorted(plastic | weak))
    strategy = LOCAL if len(on) == len(laws) else local_in(scene, on)
    where = "the whole scene" if not scene.regions else ("every region" if len(on) == len(laws)
                                                          else "regions " + ", ".join(names[i] for i in on))
    why = (f"local: local projection in {where}: the layout fails the inf-sup test in "
           f"{', '.join(names[i] for i in sorted(weak))} (median patch λ {test}; < {infsup.THRESHOLD}: pressure modes "
           "at the points that the skeleton does not resist, as on a triangle mesh with one point per triangle)")
    return strategy, why + (f"; {plastic_why}" if plastic_why else "")


def local_in(scene, on) -> Stabilization:
    """``local`` in the regions ``on`` (indices) only, named "local@<region>,<region>" (``get`` reads it back)."""
    on = tuple(sorted(int(i) for i in on))
    region_mask(scene, on)  # refuses indices the scene does not have
    return Stabilization("local@" + ",".join(scene.regions[i] for i in on), 0, 0, False, sensor_q0=0.01, local=True,
                         regions_on=on)


def refuse_unused_tau0(names, scene, sim_kwargs, what: str) -> None:
    """Refuse τ0 among ``names`` (a fit, a sweep's fields, ``wrt``) where the strategy the run would use
    adds no α = τ0 h/(ρ Vc): τ0 would move nothing (a zero gradient, identical members)."""
    if not any(regions.split_name(name)[0] == "tau0" for name in names):
        return
    kwargs = sim_kwargs or {}
    name, integrator = kwargs.get("stabilization", DEFAULT), kwargs.get("integrator", "leapfrog")
    stab = get(name, scene, integrator)
    if not stab.uses_alpha:
        why = f" (auto chose it: {choose(scene, integrator)[1]})" if name == AUTO else ""
        raise ValueError(f"{what} names 'tau0', but stabilization {stab.name!r} adds no α = τ0 h/(ρ Vc){why}: "
                         "τ0 moves nothing; pass stabilization='local' or 'adaptive' to study it")


def _laws(scene) -> tuple:
    """The law of each region (one entry for a scene without regions)."""
    return regions.materials(scene) or (scene.material,)


def region_mask(scene, on) -> np.ndarray:
    """(P,) 1 at the points of the regions ``on`` (indices), 0 elsewhere; a scalar for a scene without regions."""
    flags = np.zeros(max(len(scene.regions), 1))
    if any(not 0 <= i < len(flags) for i in on):
        raise ValueError(f"a stabilization on regions {list(on)} does not fit scene {scene.name!r}, which has "
                         f"{len(scene.regions) or 'no'} regions {list(scene.regions)}")
    flags[list(on)] = 1.0
    return flags[np.asarray(scene.point_region)] if scene.regions else flags[0]


def plastic_mask(scene) -> np.ndarray:
    """(P,) 1 at the points of regions whose law is plastic, 0 elsewhere; a scalar for a scene without
    regions (1 if its law is plastic)."""
    return region_mask(scene, [i for i, law in enumerate(_laws(scene)) if law.plastic])


def dynamic_weight(mass, v, storage, pw, q0: float):
    """W = tanh(K / (q0 U_w)) of the adaptive stabilization: K = ½ Σ_a M_a |v_a|², U_w = ½ Σ_a S_a pw_a².

    Smooth where any pore pressure is stored (gradients through the weight are exact); 0 at rest.
    """
    kinetic, stored = (0.5 * x for x in kernels.totals(mass * kernels.squared_norms(v), storage * pw**2))
    return _energy_weight(kinetic, q0 * stored)


def _energy_weight(kinetic, stored):
    """tanh(K / stored) where any energy is stored; else 1 if anything moves (at rest, or pw = 0 everywhere),
    0 at rest. The double `where` keeps derivatives finite there (K/tiny would give 0·0/0 in forward mode)."""
    some = stored > jnp.finfo(stored.dtype).tiny
    ratio = kinetic / jnp.where(some, stored, 1.0)
    return jnp.where(some, jnp.tanh(ratio), jnp.where(kinetic > 0, 1.0, 0.0))


def region_weights(model, s, v, pw, q0: float):
    """The adaptive weight W = tanh(K / (q0 U_w)) of each node's region (``dynamic_weight`` with K and U_w
    summed over the region's nodes, ``Model.node_region``): (Nn,), or a scalar for a scene of one region."""
    regions = model.node_region
    if regions is None:
        return dynamic_weight(s.mass, v, s.storage, pw, q0)
    labels = jnp.asarray(np.asarray(regions))
    n = int(np.max(np.asarray(regions))) + 1
    kinetic = jax.ops.segment_sum(s.mass * kernels.squared_norms(v), labels, n)
    stored = jax.ops.segment_sum(s.storage * pw**2, labels, n)
    return _energy_weight(kinetic, q0 * stored)[labels]  # the ½ of K and U_w cancel in their ratio


def local_flux(stencil, volume, alpha, grad_pw, weights=1.0):
    """The local projection's flux at the points: q_P = -Σ_c ω_c N_c(P) (∇pw_P - ḡ_c).

    ḡ_c = Σ_P V N_c ∇pw / Σ_P V N_c is the pw gradient averaged over node c's support and ω_c = W_c ᾱ_c
    its weight: ᾱ_c the support's mean α (Eq. 29) and W_c the node's adaptive weight. The flux is minus the
    derivative of E = Σ_c ω_c Σ_P V N_c ∇pw_P · (∇pw_P - ḡ_c) = Σ_c ω_c Σ_P V N_c |∇pw_P - ḡ_c|² ≥ 0
    (N ≥ 0): it dissipates the energy stored in the pore water for *any* ω_c ≥ 0, so the weights may vary
    from node to node and in time (a local projection stabilization, Becker & Braack 2001; the global
    projection of Dohrmann & Bochev 2004 in lumped, local form). It involves pw only (not ü), vanishes for
    a linear pw and, where Σ_c N_c(x) x̄_c = x (x̄_c the centroid of V N_c: the interior of a uniform
    layout), for a quadratic one. Two passes over the stencil: the sums into nodes and the interpolation.
    """
    d = grad_pw.shape[-1]
    m, m_alpha, *m_grad = stencil.node_sums(values=(volume, volume * alpha) + tuple(volume * grad_pw[:, i] for i in range(d)))
    omega = weights * m_alpha / m
    mean_grad = jnp.stack(m_grad, axis=-1) / m[:, None]
    back = stencil.interpolate(jnp.concatenate([omega[:, None], omega[:, None] * mean_grad], axis=1))
    return back[:, 1:] - back[:, :1] * grad_pw


def linear_local_flux(stencil, volume, alpha, grad_pw, xp, weights=1.0):
    """``local_flux`` with ḡ_c the pw gradient's *linear* fit over node c's support instead of its mean:
    q_P = -Σ_c ω_c N_c(P) (∇pw_P - ḡ_c - B_c (x_P - x̄_c)), with (ḡ_c, B_c) the least-squares fit of ∇pw
    over the support weighted by V N_c (x̄_c its centroid). (I - Π_c) is still a projector, orthogonal in
    that weighting, so E = Σ_c ω_c Σ_P V N_c |∇pw_P - Π_c ∇pw|² ≥ 0 and the flux, its derivative, dissipates
    for any ω_c ≥ 0, as the mean's. It vanishes for any pw whose gradient is linear over each support: a
    quadratic pw everywhere, on truncated supports at a boundary too (where the mean's x̄_c leaves the point
    and a steep drained boundary layer is damped as a mode: issue 18). Coordinates are taken from the
    points' mean, so the second moments do not cancel against the position (float32)."""
    d = grad_pw.shape[-1]
    x = xp - jnp.mean(xp, axis=0)
    pairs = [(i, j) for i in range(d) for j in range(i, d)]
    point_values = ((volume, volume * alpha) + tuple(volume * x[:, i] for i in range(d))
                    + tuple(volume * x[:, i] * x[:, j] for i, j in pairs)
                    + tuple(volume * grad_pw[:, i] for i in range(d))
                    + tuple(volume * grad_pw[:, i] * x[:, j] for i in range(d) for j in range(d)))
    sums = stencil.node_sums(values=point_values)
    m, m_alpha = sums[0], sums[1]
    safe = jnp.where(m > 0, m, 1.0)
    mean_x = jnp.stack(sums[2:2 + d], axis=-1) / safe[:, None]  # (Nn, d)
    second = {ij: v / safe for ij, v in zip(pairs, sums[2 + d:2 + d + len(pairs)])}
    cov = jnp.stack([jnp.stack([second[(min(i, j), max(i, j))] - mean_x[:, i] * mean_x[:, j] for j in range(d)], -1)
                     for i in range(d)], -2)  # (Nn, d, d) the support's spread
    rest = sums[2 + d + len(pairs):]
    mean_grad = jnp.stack(rest[:d], axis=-1) / safe[:, None]
    grad_x = jnp.stack([jnp.stack(rest[d + d * i: d + d * (i + 1)], -1) for i in range(d)], -2) / safe[:, None, None]
    cov_gx = grad_x - mean_grad[:, :, None] * mean_x[:, None, :]  # (Nn, d, d): Σ V N (g - ḡ)(x - x̄)ᵀ / m
    eye = jnp.eye(d, dtype=cov.dtype)
    # a support whose points do not span every direction has a singular spread: the ridge keeps it solvable,
    # sized above the round-off of C = E[xx] − x̄x̄ (ε × the raw second moment), so in float32 too
    raw = sum(second[(i, i)] for i in range(d))
    eps = jnp.finfo(cov.dtype).eps
    ridge = (1e-12 * jnp.trace(cov, axis1=-2, axis2=-1) + 16 * eps * raw + jnp.finfo(cov.dtype).tiny)[:, None, None] * eye
    slope = jnp.linalg.solve(cov + ridge, jnp.swapaxes(cov_gx, -1, -2))  # solves C Bᵀ = cov_gxᵀ
    slope = jnp.swapaxes(slope, -1, -2)  # B (Nn, d, d): ∇pw ≈ ḡ + B (x - x̄)
    omega = weights * m_alpha / safe
    offset = mean_grad - jnp.einsum("nij,nj->ni", slope, mean_x)
    nodal = jnp.concatenate([omega[:, None], omega[:, None] * offset, (omega[:, None, None] * slope).reshape(-1, d * d)], 1)
    back = stencil.interpolate(nodal)
    w, w_offset, w_slope = back[:, 0], back[:, 1:1 + d], back[:, 1 + d:].reshape(-1, d, d)
    return w_offset + jnp.einsum("pij,pj->pi", w_slope, x) - w[:, None] * grad_pw


def dme_alpha(params, s, h):
    """α = τ0 h / (ρ Vc) per point (Eq. 29), Vc = sqrt((D + Kw/n)/ρ) (Eq. 14); ``params`` per point
    (``regions.point_params``) in a scene with regions."""
    vc = p_wave_speed(params.E, params.nu, s.n, params.rho_s, params.rho_w, params.Kw)
    return params.tau0 * h / (s.rho * vc)


def wide_gradient(model, s, pw, a_pw):
    """-(1/ρ)× the "wide" pore-pressure gradient of the projection: ü_pw without its boundary term.

    ü_pw = Ms⁻¹ Σ V pw ∇N = Ms⁻¹ (∮ N pw n − Σ V N ∇pw): on a surface that is neither drained (pw = 0) nor
    fixed (ü_pw zeroed) the boundary term ∮ N pw n ≈ pw_a ∮ N_a n stays, and the projection would treat
    it as a pressure gradient: on a sealed column it grew as 1.15ⁿ from round-off (measured, any dt, τ0,
    k). Subtracting it (with the scene's lumped boundary integrals) leaves -Ms⁻¹ Σ V N ∇pw.
    """
    sc = model.scene
    if sc.boundary is None:
        return a_pw
    boundary = jnp.asarray(sc.boundary, pw.dtype)
    return jnp.where(jnp.asarray(sc.fixed), 0.0, a_pw - pw[:, None] * boundary / s.mass[:, None])


def field_roughness(points, values, k: int = 4) -> float:
    """Mean |w_P − mean of w at its k nearest points| (host, numpy): how rough a field sampled at the points
    (pw where the momentum equation reads it) is; ~h² ∇²w for a smooth field, the mode's size for a rough
    one. What the choice of ``auto`` and issue 18's bars are measured by (benchmarks/stabilization_study.py)."""
    points, values = np.asarray(points), np.asarray(values)
    d2 = ((points[:, None] - points[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    near = np.argsort(d2, axis=1)[:, :k]
    return float(np.mean(np.abs(values - values[near].mean(1))))


def get(name, scene=None, integrator="leapfrog") -> Stabilization:
    """Look a stabilization up by name (or pass a ``Stabilization`` through); ``"auto"`` is ``choose``'s for
    ``scene`` and ``integrator``."""
    if isinstance(name, Stabilization):
        return name
    if name == AUTO:
        if scene is None:
            raise ValueError('stabilization "auto" is chosen per scene: give the scene')
        return choose(scene, integrator)[0]
    if isinstance(name, str) and name.startswith("local@"):  # "local@clay,sand": what auto ran in some regions
        if scene is None or not scene.regions:
            raise ValueError(f"stabilization {name!r} names regions: give a scene that has them")
        wanted = name.partition("@")[2].split(",")
        unknown = sorted(set(wanted) - set(scene.regions))
        if unknown:
            raise ValueError(f"stabilization {name!r}: no region(s) {unknown} in scene {scene.name!r} "
                             f"(its regions: {list(scene.regions)})")
        return local_in(scene, [scene.regions.index(r) for r in wanted])
    try:
        return STABILIZATIONS[name]
    except KeyError:
        raise ValueError(f"unknown stabilization {name!r}; valid names are {sorted([AUTO, *STABILIZATIONS])}") from None

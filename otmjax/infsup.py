"""Whether a layout carries spurious pore-pressure modes that show at the material points: a numerical
inf-sup test (Chapelle & Bathe 1993) of the equal-order u-pw coupling, what ``stabilization="auto"`` reads.

pw lives at the nodes (w = N q at the points) as u does. With the coupling G = Dᵀ V N (the nodal force of a
pw field, D the divergence at the points) and the skeleton's stiffness K at rest, a pressure field at the
points that the skeleton hardly feels has a small

    λ(w) = (V w)ᵀ D K⁻¹ Dᵀ (V w) / (wᵀ V w)        (w = N q, over the fields visible at the points),

and it is neither resisted nor damped by the momentum equation: a spurious mode that probes and the physics
read. Fields in N's null space (a nodal checkerboard on one point per cell: zero at every point) are left
out: they are not in the field. λ is scaled by D = λ + 2μ, so smooth fields give λ ≈ 1 whatever h; a layout
is inf-sup stable when min λ stays bounded under refinement and unstable when it falls (as h² on a triangle
mesh). K is a reference tangent, isotropic with ν = ``NU`` (the test judges the layout; whether a law's
plastic flow makes the skeleton isochoric is ``stabilization.choose``'s other rule).

Measured (session 18, ``benchmarks/stabilization_study.py infsup``): min λ on the strip footing's box
layout 0.955 / 0.960 / 0.961 / 0.961 at h = 1 / 0.5 / 0.25 / 0.125 m; on a triangle mesh of it (one point per
triangle) 7.4e-3 / 2.1e-3 / 5.5e-4 / 1.4e-4 (h = 0.125 m and the gmsh example's 1.3e-2 from a first, independent
version's survey); the columns 0.95-0.96; the vertical cut with 2 × 2 points per cell 3.5e-2 / 9.6e-3 at h =
0.83 / 0.42 m, with one 0.78 / 0.775. The whole test is a dense eigenproblem (``global_inf_sup``, O(n³), up to
3,000 nodes); ``patch_inf_sup`` takes it on patches of radius ``RADIUS`` h (the u outside clamped, so a
uniform and a linear pw, which a clamped patch cannot feel, are left out too): median patch λ 0.975-0.985 on
the stable layouts, 0.39-0.42 on the unstable ones, independent of h (the survey: every patch ≥ 0.84 stable,
≤ 0.43 unstable), tens of ms a patch in 2-D (3-D not measured); ``region_inf_sup`` samples a few patches per
region and keeps its answer by layout.
"""

from __future__ import annotations

import jax
import numpy as np

NU = 0.3  # Poisson's ratio of the reference tangent
RADIUS = 3.0  # patch radius in point spacings
THRESHOLD = 0.6  # a region whose median patch λ is below this has spurious pressure modes at its points
PATCHES = 8  # patches per region
_CACHE: dict = {}  # the operators of the last layout
_VERDICTS: dict = {}  # region_inf_sup's answers by layout: a few floats each


class Operators:
    """The layout's discrete operators at rest (numpy / scipy.sparse): N (P × Nn) point values of nodal
    fields, the points' gradients ``dN`` (P, K, d) with their node indices ``nbr``, volumes ``V``, positions
    ``xp``, the free displacement components and the non-drained nodes. Built with the default Params (the
    LME γ is all the layout's shape functions read), in float64 whatever the run's precision: in float32 the
    shape functions' round-off (~1e-7) makes the equal-order fields that are zero at the points look
    visible to the test (``vis_tol``) and unfelt, so the oedometer column's λ read 3.7e-7 instead of 0.975
    and ``auto`` stabilized it in float32 only (a smaller dt, 9,245 steps against 6,015; measured)."""

    def __init__(self, scene):
        import scipy.sparse as sp

        from .params import Params
        from .stabilization import NONE
        from .step import build_model, rest_state

        with jax.enable_x64(True):  # float64 for the test even in a float32 session (class docstring)
            params = Params()  # the LME locality γ at its default: the layout's shape functions
            model = build_model(scene, params, NONE)
            s0 = rest_state(model, params, np.float64)
            mask = np.asarray(s0.mask)
            self.nbr = np.asarray(s0.nbr)
            values = np.where(mask, np.asarray(s0.N), 0.0)
            self.dN = np.where(mask[..., None], np.asarray(s0.dN), 0.0)
            self.V = np.asarray(s0.volume)
            self.xp = np.asarray(s0.xp)
        n_points, width = values.shape
        self.n_nodes, self.d = scene.nodes.shape
        rows = np.repeat(np.arange(n_points), width)
        self.N = sp.csr_matrix((values.ravel(), (rows, self.nbr.ravel())), shape=(n_points, self.n_nodes))
        # every node a point's stencil touches (its gradient may be nonzero where N is ~0)
        touch = sp.csr_matrix((np.where(mask, 1.0, 0.0).ravel(), (rows, self.nbr.ravel())), shape=self.N.shape)
        self.touch, self.touch_by_node = touch.tocsr(), touch.T.tocsr()
        self.free = ~np.asarray(scene.fixed).astype(bool).reshape(self.n_nodes, self.d)
        self.pressure_nodes = ~np.asarray(scene.drained).astype(bool)
        self.h = np.broadcast_to(np.asarray(scene.point_spacing, float), (n_points,))

    def tangent(self):
        """Lamé constants of the reference tangent with D = λ + 2μ = 1."""
        lam, mu = NU / ((1 + NU) * (1 - 2 * NU)), 1.0 / (2 * (1 + NU))
        scale = 1.0 / (lam + 2 * mu)
        return lam * scale, mu * scale

    def _local_dofs(self, points, dofs):
        """(n, K·d): each point's stencil dofs (slot-major, component-minor) as indices into ``dofs``, -1 where not in it."""
        index = np.full(self.n_nodes * self.d, -1)
        index[dofs] = np.arange(len(dofs))
        return index[(self.nbr[points][..., None] * self.d + np.arange(self.d)).reshape(len(points), -1)]

    def stiffness(self, points, dofs):
        """K restricted to ``dofs`` ((node, component) pairs as node·d + i) from the ``points``' terms."""
        lam, mu = self.tangent()
        d, dof = self.d, self._local_dofs(points, dofs)
        out, eye = np.zeros((len(dofs), len(dofs))), np.eye(d)
        for p, point in enumerate(points):  # a point at a time: a 3-D stencil's block is (K d)² ~ 3e5 entries
            sel = np.flatnonzero(dof[p] >= 0)
            g = self.dN[point].reshape(-1)[sel]  # the gradient's components on the kept dofs
            node, comp = np.divmod(sel, d)  # (stencil slot, component) of each kept dof
            grad = self.dN[point][node]  # (m, d): the gradient of each kept dof's node
            # K[(a,i),(b,k)] = V (λ g_ai g_bk + μ δ_ik g_a·g_b + μ g_ak g_bi)
            block = (lam * np.outer(g, g) + mu * eye[comp][:, comp] * (grad @ grad.T)
                     + mu * grad[:, comp].T * grad[:, comp]) * self.V[point]
            # add.at: a padded slot may repeat a node (its terms are zero)
            np.add.at(out, (dof[p, sel][:, None], dof[p, sel][None, :]), block)
        return out

    def divergence(self, points, dofs):
        """(len(points), len(dofs)): the divergence at ``points`` of a nodal displacement on ``dofs``."""
        dof = self._local_dofs(points, dofs)
        g = self.dN[points].reshape(len(points), -1)
        out = np.zeros((len(points), len(dofs)))
        rows, cols = np.nonzero(dof >= 0)
        np.add.at(out, (rows, dof[rows, cols]), g[rows, cols])
        return out


def layout_key(scene) -> str:
    """A hash of what the test reads: the nodes, points, volumes, spacings, fixed and drained sets, regions."""
    import hashlib

    digest = hashlib.sha1()
    for a in (scene.nodes, scene.points, scene.volumes, scene.point_spacing, scene.fixed, scene.drained,
              np.asarray(scene.point_region) if scene.regions else np.zeros(0)):
        a = np.ascontiguousarray(np.asarray(a))
        digest.update(str((a.shape, a.dtype)).encode() + a.tobytes())
    digest.update(repr((scene.regions, scene.remap_every)).encode())
    return digest.hexdigest()


def operators(scene) -> Operators:
    key = layout_key(scene)
    if key not in _CACHE:
        _CACHE.clear()  # one layout at a time: a sweep or a fit asks again for the same
        _CACHE[key] = Operators(scene)
    return _CACHE[key]


def _smallest(points, p_nodes, ops, affine: bool, vis_tol=1e-10) -> float:
    """min λ over the fields on ``p_nodes`` visible at ``points`` (module docstring), with the displacement
    free on every node those points touch (the rest clamped); ``affine``: a uniform and a linear field at
    the points left out as well."""
    import scipy.linalg as sla

    u_nodes = np.unique(ops.touch[points].indices)
    dofs = (u_nodes[:, None] * ops.d + np.arange(ops.d)).ravel()
    dofs = dofs[ops.free.ravel()[dofs]]
    every = np.unique(ops.touch_by_node[u_nodes].indices)  # every point whose stencil reaches those nodes
    if not len(dofs):
        return np.nan
    K = ops.stiffness(every, dofs)
    felt = np.diag(K) > 1e-12 * np.max(np.diag(K))  # a node in a stencil where LME's weight underflows to 0
    dofs, K = dofs[felt], K[np.ix_(felt, felt)]  # has no stiffness and no coupling: nothing to solve for
    if not len(dofs):
        return np.nan
    Nq = ops.N[points][:, p_nodes].toarray()
    V = ops.V[points]
    s, U = sla.eigh(Nq.T @ (V[:, None] * Nq))
    keep = s > vis_tol * s[-1]
    Q = U[:, keep] / np.sqrt(s[keep])  # qᵀ S q = 1 on the visible fields
    W = Nq @ Q  # their values at the points
    GQ = ops.divergence(points, dofs).T @ (V[:, None] * W)
    try:
        A = GQ.T @ sla.cho_solve(sla.cho_factor(K), GQ)
    except np.linalg.LinAlgError:  # rigid motions left free (a scene held by plates only): Dᵀ is orthogonal
        A = GQ.T @ sla.pinvh(K) @ GQ  # to them (Σ ∇N = 0), so the pseudo-inverse is the inverse on its range
    A = 0.5 * (A + A.T)
    if affine:
        x = ops.xp[points]
        basis = np.column_stack([np.ones(len(points)), x - x.mean(0)])
        Z = sla.null_space((basis * V[:, None]).T @ W)
        A = Z.T @ A @ Z
    if not A.size:
        return np.nan
    return float(sla.eigh(A, eigvals_only=True, subset_by_index=[0, 0])[0])


def global_inf_sup(scene) -> float:
    """min λ of the whole layout (dense, O(n³): for scenes of up to 3,000 nodes)."""
    ops = operators(scene)
    if ops.n_nodes > 3000:
        raise ValueError(f"global_inf_sup is a dense eigenproblem: {ops.n_nodes} nodes is too many (≤ 3,000); "
                         "use patch_inf_sup")
    return _smallest(np.arange(len(ops.V)), np.flatnonzero(ops.pressure_nodes), ops, affine=False)


def patch_inf_sup(scene, centres, spacings=None) -> np.ndarray:
    """λ on the patch of radius ``RADIUS`` h around each centre (positions (n, d); h the point spacing there,
    ``spacings``, else that of the nearest point), uniform and linear point fields left out (a clamped patch
    cannot feel them); NaN where a patch holds too few pressure nodes to have a field beyond those."""
    ops = operators(scene)
    nodes = np.asarray(scene.nodes)
    centres = np.atleast_2d(np.asarray(centres, float))
    if spacings is None:
        spacings = [ops.h[np.argmin(np.linalg.norm(ops.xp - c, axis=1))] for c in centres]
    out = []
    for c, h in zip(centres, spacings):
        near = np.linalg.norm(nodes - c, axis=1) <= RADIUS * h
        p_nodes = np.flatnonzero(near & ops.pressure_nodes)
        if len(p_nodes) < ops.d + 2:
            out.append(np.nan)
            continue
        points = np.unique(ops.N[:, p_nodes].tocoo().row)
        out.append(_smallest(points, p_nodes, ops, affine=True))
    return np.array(out)


def _spread(xp, count):
    """Indices of up to ``count`` points spread over ``xp`` (farthest-point sampling from the centroid's nearest)."""
    chosen = [int(np.argmin(np.linalg.norm(xp - xp.mean(0), axis=1)))]
    dist = np.linalg.norm(xp - xp[chosen[0]], axis=1)
    while len(chosen) < min(count, len(xp)):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(xp - xp[chosen[-1]], axis=1))
    return np.array(chosen)


def region_inf_sup(scene, patches: int = PATCHES) -> list[tuple[float, float]]:
    """(median, min) patch λ of each region (one entry for a scene without regions), from up to
    ``patches`` patches centred on points spread over the region."""
    key = (layout_key(scene), patches)
    if key in _VERDICTS:
        return _VERDICTS[key]
    ops = operators(scene)
    labels = np.asarray(scene.point_region) if scene.regions else np.zeros(len(ops.V), int)
    out = []
    for r in range(len(scene.regions) or 1):
        idx = np.flatnonzero(labels == r)
        chosen = idx[_spread(ops.xp[idx], patches)]
        lam = patch_inf_sup(scene, ops.xp[chosen], ops.h[chosen])
        lam = lam[np.isfinite(lam)]
        out.append((float(np.median(lam)), float(np.min(lam))) if lam.size else (np.inf, np.inf))
    _VERDICTS[key] = out
    return out

"""Regions: layered soils, each region with its own constitutive law and its own parameters.

A scene names its regions (``Scene.regions``, one law each in ``Scene.region_materials``) and gives the
region of every material point (``Scene.point_region``). ``Params.regions`` holds per-region values,
``{"clay": {"k": 1e-8, "E": 2e6}, ...}``, written ``"k@clay"`` wherever a parameter is named (``replace``,
``calibrate(fit=...)``, ``sweep``); a field a region does not set takes the scene-wide value. The values
are JAX leaves, so ``jax.grad`` gives the derivative with respect to each layer's k, E, ...

The step reads two views: ``point_params`` (fields that vary by point as (P,) arrays, for the mass,
storage, porosity and Darcy terms) and ``stress`` (each region's law on its own points with its own
scalar parameters). A scene without regions, or whose regions share one law and no material value, takes
the single-law path unchanged: physics a scene does not use is not traced. Which path runs is structural (which
fields some region sets, not their values): a region's k equal to the scene's still switches the fluid-
inertia term to its weak form (``step.pressure_rate``).
"""

from __future__ import annotations

import copy

import jax.numpy as jnp
import numpy as np

# Fields a region may set (the soil's; the water's density, gravity, the load and the LME locality are the
# scene's). MATERIAL_FIELDS are those the constitutive laws read (Ehlers-Eipper reads n0).
REGION_FIELDS = ("E", "nu", "n0", "rho_s", "Kw", "k", "cohesion", "phi", "psi", "hardening")
MATERIAL_FIELDS = frozenset({"E", "nu", "n0", "cohesion", "phi", "psi", "hardening"})


class Labels:
    """The region index of every point, as a static scene field (hashable: the step's per-region gathers
    need the indices at trace time). ``np.asarray(labels)`` gives the (P,) int array."""

    __slots__ = ("_array", "_hash")

    def __init__(self, labels):
        array = np.array(labels, dtype=np.int32).reshape(-1)
        array.setflags(write=False)
        self._array = array
        self._hash = hash(array.tobytes())

    def __array__(self, dtype=None, copy=None):
        return self._array if dtype is None else self._array.astype(dtype)

    @property
    def shape(self):
        return self._array.shape

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return isinstance(other, Labels) and self._hash == other._hash and np.array_equal(self._array, other._array)

    def __repr__(self):
        return f"Labels({self._array.tolist() if len(self._array) <= 8 else f'<{len(self._array)} points>'})"


def as_labels(labels):
    return labels if labels is None or isinstance(labels, Labels) else Labels(labels)


def split_name(name: str) -> tuple[str, str | None]:
    """``"k@clay"`` → ``("k", "clay")``; ``"k"`` → ``("k", None)``."""
    field, at, region = name.partition("@")
    if at and (not field or not region):
        raise ValueError(f"parameter name {name!r}: write a per-region value as 'field@region', e.g. 'k@clay'")
    return field, (region if at else None)


def region_params(params, region: str):
    """The scalar ``Params`` of one region: the scene-wide values with the region's own in their place."""
    own = params.regions.get(region, {})
    if not own:
        return params
    return _with_fields(params, own)


def varying_fields(params) -> list[str]:
    """The fields some region sets (sorted): those that vary by point."""
    return sorted({f for values in params.regions.values() for f in values})


def point_params(scene, params):
    """``params`` with every field some region sets as a (P,) array over the material points (a gather of
    the per-region values: differentiable). Unchanged for a scene without regions."""
    fields = varying_fields(params) if scene.point_region is not None else []
    if not fields:
        return params
    idx = np.asarray(scene.point_region)
    columns = []
    for f in fields:
        base = jnp.asarray(getattr(params, f))
        per_region = [jnp.asarray(params.regions.get(r, {}).get(f, base), base.dtype) for r in scene.regions]
        columns.append(jnp.stack(per_region)[idx])
    return _with_fields(params, dict(zip(fields, columns)))


def _with_fields(params, values: dict):
    """A copy of ``params`` with fields replaced, without re-validating (the values come from validated
    params; a (P,) column would be checked point by point on the host)."""
    new = copy.copy(params)
    for f, v in values.items():
        object.__setattr__(new, f, v)
    return new


def split_laws(scene, params) -> bool:
    """True when the stress is computed region by region: the regions' laws differ, or a region sets a
    material value. Static (it depends on the scene and on which fields are set, not on their values)."""
    if not scene.regions:
        return False
    laws_differ = any(m != scene.material for m in materials(scene))
    return laws_differ or any(MATERIAL_FIELDS & set(v) for v in params.regions.values())


def materials(scene) -> tuple:
    """The law of each region (the scene's law where ``region_materials`` is empty)."""
    return scene.region_materials or (scene.material,) * len(scene.regions)


def point_index(scene) -> list[np.ndarray]:
    """The material points of each region (numpy index arrays, in region order)."""
    labels = np.asarray(scene.point_region)
    return [np.flatnonzero(labels == r) for r in range(len(scene.regions))]


def init_history(scene, params, n_points: int, dtype):
    """The laws' history: one law's over all points, or a tuple of each region's over its points."""
    if not split_laws(scene, params):
        return scene.material.init_history(n_points, dtype)
    return tuple(m.init_history(len(i), dtype) for m, i in zip(materials(scene), point_index(scene)))


def stress(scene, params, H, dF, history, effective_stress):
    """(τ', history, εᵖ) of every point: ``effective_stress(law, params, H, dF, history)`` once for the
    single-law path, else per region on its own points with its own scalar parameters."""
    if not split_laws(scene, params):
        return effective_stress(scene.material, params, H, dF, history)
    tau = jnp.zeros_like(H)
    eps_p = jnp.zeros(H.shape[:-2], H.dtype)
    histories = []
    for name, law, idx, hist in zip(scene.regions, materials(scene), point_index(scene), history):
        t_r, h_r, e_r = effective_stress(law, region_params(params, name), H[idx], dF[idx], hist)
        tau = tau.at[idx].set(t_r)
        eps_p = eps_p.at[idx].set(e_r)
        histories.append(h_r)
    return tau, tuple(histories), eps_p


def scalar_views(scene, params) -> list:
    """The scene-wide params and every region's (for bounds and checks that take the worst case)."""
    return [params] + [region_params(params, r) for r in scene.regions if r in params.regions]


def check(scene, params) -> None:
    """Refuse per-region values for regions the scene does not have, and validate each region's law on
    the region's parameters (before the first step)."""
    unknown = sorted(set(params.regions) - set(scene.regions))
    if unknown:
        have = list(scene.regions) or "none"
        raise ValueError(f"params.regions names region(s) {unknown} that scene {scene.name!r} does not have "
                         f"(its regions: {have})")
    if scene.regions:
        for name, law in zip(scene.regions, materials(scene)):
            try:
                law.validate(region_params(params, name))
            except ValueError as err:
                raise ValueError(f"region {name!r}: {err}") from None


def layer_index(layers, height: float, elevation, rows) -> np.ndarray:
    """The layer of each ``elevation`` for ``layers = ((name, thickness), ...)`` top down over ``height``,
    after checking the thicknesses (> 0, summing to ``height``) and that every interface lies on one of the
    grid's ``rows`` (elevations), so no cell straddles two layers."""
    thickness = np.asarray([float(t) for _, t in layers])
    if np.any(thickness <= 0) or abs(thickness.sum() - height) > 1e-9 * height:
        raise ValueError(f"layers {list(layers)}: thicknesses must be > 0 and sum to height = {height:g} m")
    tops = height - np.concatenate([[0.0], np.cumsum(thickness)])  # interface elevations, top down
    rows = np.asarray(rows, float)
    for z in tops[1:-1]:
        if np.min(np.abs(rows - z)) > 1e-9 * height:
            raise ValueError(f"layer interface at elevation {z:g} m is not on a grid line (rows at {rows.tolist()})")
    return np.clip(np.searchsorted(-tops, -np.asarray(elevation), side="right") - 1, 0, len(layers) - 1)

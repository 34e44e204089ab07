"""Boundary conditions by name, each with its own history, and the forces on constrained boundaries.

A scene's original conditions (``traction`` × ``load_history``, ``prescribed`` × ``load_history``) share
one history. Named conditions add to them, each with its own:

- a named load: nodal forces ``load_tractions[l]`` per unit ``params.load``, times ``loads[l].history(t)``;
- a ``Motion``: the components it names of its nodes move to ``displacement × history(t)`` [m] (those
  components are in ``scene.fixed``); with a ``normal`` it is a rigid plate under displacement control;
- a support: a named boundary whose reaction is recorded, Σ over its nodes of the force the soil exerts
  on the components the boundary's own conditions constrain, f_ext − f_int (ü = 0 or prescribed there:
  the support's force with its sign reversed; inertia of a prescribed motion left out). A corner node
  counts in both its sides for the components both constrain.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .loads import Ramp
from .regions import Labels, as_labels
from .stencil import Stencil


class NamedLoad(eqx.Module):
    """The history of one named load (its nodal forces are ``Scene.load_tractions[i]``)."""

    name: str = eqx.field(static=True)
    history: Callable = eqx.field(static=True)


class Motion(eqx.Module):
    """Prescribed displacement of the nodes ``nodes``: component i moves to ``displacement[i] × history(t)``
    [m], ``None`` where it is not prescribed. ``normal`` ("+y", ...): a rigid plate under displacement
    control on that boundary, recorded in ``Result.plates`` (displacement along the outward normal, the
    soil's force on it along the normal)."""

    name: str = eqx.field(static=True)
    nodes: Labels = eqx.field(static=True, converter=as_labels)
    displacement: tuple = eqx.field(static=True, converter=tuple)
    history: Callable = eqx.field(static=True, default=Ramp(1.0))
    normal: str | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if np.asarray(self.nodes).size == 0:
            raise ValueError(f"prescribed displacement on {self.name!r}: the boundary has no nodes")
        if all(v is None for v in self.displacement):
            raise ValueError(f"prescribed displacement on {self.name!r}: it names no component")
        for v in self.displacement:
            if v is not None and not np.isfinite(v):
                raise ValueError(f"prescribed displacement on {self.name!r}: {v!r} must be a finite number [m]")

    def components(self) -> list[int]:
        return [i for i, v in enumerate(self.displacement) if v is not None]

    def field(self, n_nodes: int) -> np.ndarray:
        """(Nn, d) displacement at history = 1."""
        out = np.zeros((n_nodes, len(self.displacement)))
        for i in self.components():
            out[np.asarray(self.nodes), i] = self.displacement[i]
        return out


def check(scene) -> None:
    """Named conditions that fit the scene: shapes, dimensions, prescribed components in ``fixed``."""
    nn, d = scene.nodes.shape
    if len(scene.loads) != (0 if scene.load_tractions is None else scene.load_tractions.shape[0]):
        raise ValueError(f"scene {scene.name!r}: {len(scene.loads)} named loads for load_tractions of shape "
                         f"{None if scene.load_tractions is None else scene.load_tractions.shape}")
    if scene.load_tractions is not None and scene.load_tractions.shape[1:] != (nn, d):
        raise ValueError(f"scene {scene.name!r}: load_tractions has shape {scene.load_tractions.shape}, "
                         f"expected ({len(scene.loads)}, {nn}, {d})")
    for motion in scene.motions:
        idx = np.asarray(motion.nodes)
        if len(motion.displacement) != d:
            raise ValueError(f"prescribed displacement on {motion.name!r}: {len(motion.displacement)} components "
                             f"in a {d}-D scene")
        if idx.min() < 0 or idx.max() >= nn:
            raise ValueError(f"prescribed displacement on {motion.name!r}: node indices outside 0..{nn - 1}")
        free = ~scene.fixed[np.ix_(idx, motion.components())]
        if free.any():
            raise ValueError(f"prescribed displacement on {motion.name!r}: {int(free.sum())} prescribed components "
                             "are not marked in scene.fixed")
    for name, nodes, comps in scene.supports:
        idx = np.asarray(nodes)
        if idx.size == 0:
            raise ValueError(f"support {name!r} has no nodes")
        if not comps or not scene.fixed[np.ix_(idx, list(comps))].all():
            raise ValueError(f"support {name!r}: its components {list(comps)} must be fixed or prescribed on its nodes")
    for what, group in (("named loads", [load.name for load in scene.loads]),
                        ("prescribed displacements", [m.name for m in scene.motions]),
                        ("supports", [support[0] for support in scene.supports])):
        if len(set(group)) != len(group):
            raise ValueError(f"scene {scene.name!r}: its {what} repeat a name ({group}): one per boundary")


def external_force(scene, params, t, mass, dtype):
    """f_ext (Nn, d): load × history(t) × traction, the named loads, and gravity on the lumped mass."""
    f_ext = params.load * scene.load_history(t) * jnp.asarray(scene.traction, dtype)
    if scene.loads:
        for load, traction in zip(scene.loads, scene.load_tractions, strict=True):
            f_ext = f_ext + params.load * load.history(t) * jnp.asarray(traction, dtype)
    if scene.gravity:
        f_ext = f_ext + mass[:, None] * gravity_vector(params, scene.dim, dtype)
    return f_ext


def gravity_vector(params, d: int, dtype):
    return jnp.zeros(d, dtype).at[d - 1].set(-params.g)


def has_prescribed(scene) -> bool:
    return scene.prescribed is not None or bool(scene.motions)


def prescribed_displacement(scene, params, t):
    """Displacement of the constrained components at time t: load · history(t) · scene.prescribed and each
    motion's displacement × its history(t) (zero on the components nothing prescribes)."""
    u = 0.0
    if scene.prescribed is not None:
        u = params.load * scene.load_history(t) * jnp.asarray(scene.prescribed)
    for motion in scene.motions:
        u = u + motion.history(t) * jnp.asarray(motion.field(scene.n_nodes))
    return u


def internal_force(s):
    """f_int (Nn, d) = Σ_P V (σ' − pw I) ∇N of the state ``s``."""
    st = Stencil(s.nbr, s.mask, s.N, s.dN, s.x.shape[0])
    V = s.volume
    f_eff, f_pw = st.node_sums(divergences=(V[:, None, None] * s.sigma,), gradients=(V * st.interpolate(s.pw),))
    return f_eff - f_pw


def reaction_force(model, params, s):
    """Force of the body on the nodes whose displacement ``scene.prescribed`` sets (e.g. on a rigid footing),
    (d,) [N/m]: -Σ over those nodes of Σ_P V (σ' - pw I) ∇N (quasi-static: inertia and traction on them are
    left out). A footing pushed down into the soil feels an upward, positive-y reaction."""
    on = jnp.asarray(np.any(model.scene.prescribed != 0, axis=1))[:, None]
    return -jnp.sum(jnp.where(on, internal_force(s), 0.0), axis=0)


def records(model, params, s) -> tuple[dict, dict]:
    """({support: (d,) force of the soil on it}, {plate under displacement control: {"displacement",
    "force"}}) of the state ``s`` (both empty, and nothing computed, for a scene without them)."""
    sc = model.scene
    if not sc.supports:
        return {}, {}
    f_net = external_force(sc, params, s.t, s.mass, s.pw.dtype) - internal_force(s)
    f_net = jnp.where(jnp.asarray(sc.fixed), f_net, 0.0)
    reactions = {}
    for name, nodes, comps in sc.supports:
        on = np.zeros(sc.dim, bool)
        on[list(comps)] = True
        reactions[name] = jnp.where(on, jnp.sum(f_net[np.asarray(nodes)], axis=0), 0.0)
    plates = {}
    for motion in sc.motions:
        if motion.normal is not None:
            i, sign = "xyz".index(motion.normal[1]), 1.0 if motion.normal[0] == "+" else -1.0
            plates[motion.name] = {"displacement": sign * jnp.mean(s.u[np.asarray(motion.nodes), i]),
                                   "force": sign * jnp.sum(f_net[np.asarray(motion.nodes), i])}
    return reactions, plates

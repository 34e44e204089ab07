"""Rigid plates under force control: a boundary whose nodes move as one body along its normal.

A ``Plate`` names boundary nodes and the axis of its outward normal (the soil's outward normal there:
"+y" for a plate on the top surface). It pushes into the soil with ``force × history(t)`` [N/m in 2-D,
N in 3-D]; its displacement along the normal is an unknown of the step: all its nodes share one normal
acceleration, that of a body of their lumped mass under the force and the soil's reaction,

    (Σ_a m_a) ü_n = Σ_a (f_ext − f_int)_a · n − force(t),

so the plate stays rigid (equal normal velocities stay equal) and, once the waves have died out, the
soil's reaction equals the applied force. Tangentially it is ``"free"`` (each node its own) or ``"fixed"``.
Normals along the coordinate axes (oedometers, footings, Mandel plates). The force is the scene's number,
not a ``Params`` leaf: sweeping or fitting ``load`` does not move it (``calibrate`` refuses that).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .loads import Step
from .regions import Labels, as_labels

AXES = {"x": 0, "y": 1, "z": 2}


class Plate(eqx.Module):
    """A rigid plate on the nodes ``nodes`` (indices) with outward normal ``normal`` ("+y", "-x", ...),
    driven by ``force × history(t)`` pushing into the soil; ``tangential`` "free" or "fixed"."""

    name: str = eqx.field(static=True)
    nodes: Labels = eqx.field(static=True, converter=as_labels)
    normal: str = eqx.field(static=True)
    force: float = eqx.field(static=True)
    history: Callable = eqx.field(static=True, default=Step())
    tangential: str = eqx.field(static=True, default="free")

    def __check_init__(self):
        if len(self.normal) != 2 or self.normal[0] not in "+-" or self.normal[1] not in AXES:
            raise ValueError(f"plate {self.name!r}: normal = {self.normal!r} must be an axis with its sign, "
                             "'+x', '-x', '+y', '-y', '+z' or '-z' (the soil's outward normal under the plate)")
        if self.tangential not in ("free", "fixed"):
            raise ValueError(f"plate {self.name!r}: tangential = {self.tangential!r} must be 'free' or 'fixed'")
        if np.asarray(self.nodes).size == 0:
            raise ValueError(f"plate {self.name!r} has no nodes")
        if not np.isfinite(self.force):
            raise ValueError(f"plate {self.name!r}: force = {self.force!r} must be finite")

    @property
    def axis(self) -> int:
        return AXES[self.normal[1]]

    @property
    def sign(self) -> float:
        return 1.0 if self.normal[0] == "+" else -1.0

    def index(self) -> np.ndarray:
        return np.asarray(self.nodes)


def check(scene) -> None:
    """Plates within the scene's nodes and dimension, on no fixed normal component, one plate per node."""
    owner = {}
    for plate in scene.plates:
        idx = plate.index()
        if plate.axis >= scene.dim:
            raise ValueError(f"plate {plate.name!r}: normal {plate.normal!r} in a {scene.dim}-D scene")
        if idx.min() < 0 or idx.max() >= scene.n_nodes:
            raise ValueError(f"plate {plate.name!r}: node indices outside 0..{scene.n_nodes - 1}")
        fixed = np.flatnonzero(scene.fixed[idx, plate.axis])
        if fixed.size:
            raise ValueError(f"plate {plate.name!r}: {fixed.size} of its nodes have their normal component "
                             f"({plate.normal[1]}) fixed or prescribed, which contradicts a plate that moves "
                             f"along it (node {int(idx[fixed[0]])}); free that component")
        for a in idx.tolist():
            if a in owner:
                raise ValueError(f"node {a} belongs to plates {owner[a]!r} and {plate.name!r}")
            owner[a] = plate.name


def force(plate: Plate, t):
    return plate.force * plate.history(t)


def constrain(scene, t, f_net, f_pw, mass, acc, acc_pw):
    """(ü, ü_pw) with each plate's nodes given the plate's normal acceleration (and zero tangential
    acceleration where fixed); ``f_net`` = f_ext − f_int and ``f_pw`` its pore-pressure part (Nn, d)."""
    for plate in scene.plates:
        idx, i = plate.index(), plate.axis
        m = jnp.sum(mass[idx])
        a_n = (jnp.sum(f_net[idx, i]) - plate.sign * force(plate, t)) / m
        acc = acc.at[idx, i].set(a_n)
        acc_pw = acc_pw.at[idx, i].set(jnp.sum(f_pw[idx, i]) / m)
        if plate.tangential == "fixed":
            others = [j for j in range(scene.dim) if j != i]
            acc = acc.at[np.ix_(idx, others)].set(0.0)
            acc_pw = acc_pw.at[np.ix_(idx, others)].set(0.0)
    return acc, acc_pw


def records(scene, s) -> dict:
    """{plate: {"displacement": u·n [m] (negative when pushed into the soil), "force": the soil's reaction
    along the outward normal [N/m or N]}} of the state ``s``: from its acceleration, R = F(t) + n·(Σ m) ü_n."""
    out = {}
    for plate in scene.plates:
        idx, i = plate.index(), plate.axis
        m = jnp.sum(s.mass[idx])
        a_n = jnp.mean(s.a[idx, i])
        out[plate.name] = {"displacement": plate.sign * jnp.mean(s.u[idx, i]),
                           "force": force(plate, s.t) + plate.sign * m * a_n}
    return out

"""The static description of a problem: layout, boundary sets, loads, probes and which physics is on.

A ``Scene`` never changes during a run; changing it re-compiles. Its arrays are numpy (they enter the
jitted step as non-differentiable inputs); its configuration fields are static.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from collections.abc import Callable
from typing import Any

import equinox as eqx
import numpy as np

from .conditions import check as _check_conditions
from .loads import Ramp
from .plates import check as _check_plates
from .regions import as_labels


class Scene(eqx.Module):
    """Geometry, boundary conditions, loads, probes and physics flags of one problem (SI units).

    Arrays: ``nodes (Nn, d)`` initial node positions; ``points (P, d)`` material points; ``volumes (P,)``
    initial volumes V0; ``point_spacing (P,)`` local nodal spacing h at each point (LME β = γ/h², α and the
    CFL bound use it); ``fixed (Nn, d)`` fixed displacement components; ``drained (Nn,)`` nodes with
    pw = 0; ``traction (Nn, d)`` nodal force per unit load amplitude (load · history(t) · traction);
    ``prescribed (Nn, d)`` displacement per unit load amplitude for imposed-displacement scenes;
    ``boundary (Nn, d)`` the boundary integrals ∮ N_a n dΓ (lumped), which switch on the integration
    consistency correction of the gradients (``stencil.consistent_gradients``).

    Regions (``otmjax.regions``): ``regions`` names them, ``point_region (P,)`` gives each point's index
    into ``regions``, and ``region_materials`` each region's law (empty: ``material`` everywhere).
    Per-region parameters live in ``Params.regions``. ``plates``: ``otmjax.plates.Plate`` s, rigid plates
    under force control on boundary nodes. ``loads`` / ``load_tractions``, ``motions``, ``supports``:
    named loads and prescribed displacements with their own histories, and the boundaries whose reaction
    is recorded (``otmjax.conditions``; ``scenes.from_mesh`` builds them from boundary names).
    """

    name: str = eqx.field(static=True)
    nodes: np.ndarray
    points: np.ndarray
    volumes: np.ndarray
    point_spacing: np.ndarray
    fixed: np.ndarray
    drained: np.ndarray
    traction: np.ndarray
    material: Any = eqx.field(static=True)
    load_history: Callable = eqx.field(static=True, default=Ramp(1.0))
    prescribed: np.ndarray | None = None
    boundary: np.ndarray | None = None  # (Nn, d) ∮ N_a n dΓ per node; enables consistent integration
    gravity: bool = eqx.field(static=True, default=False)
    # ((name, (x, y)), ...) in the initial configuration; positions as floats (numpy scalars from a user's depths
    # would make equinox warn of arrays set static)
    probes: tuple = eqx.field(static=True, default=(), converter=lambda v: tuple(_probe(p) for p in v))
    snapshot_times: tuple = eqx.field(static=True, default=())
    t_end: float = eqx.field(static=True, default=1.0)
    remap_every: int = eqx.field(static=True, default=1)  # LME re-map cadence in steps; 0 = never
    neighbor_every: int = eqx.field(static=True, default=1)  # neighbour search cadence in re-maps; 0 = never
    capacity: int | None = eqx.field(static=True, default=None)  # neighbour capacity K (None = from layout)
    capacity_slack: float = eqx.field(static=True, default=1.5)  # K = slack × the initial largest count (1 if never re-searched)
    lme_tol0: float = eqx.field(static=True, default=1e-6)  # LME cut-off: exp(-β r²) > tol0
    profile_x: float | None = eqx.field(static=True, default=None)  # vertical line for pw-vs-depth plots
    # how probes and profiles read pw: "points" (default), a quadratic fit through the nearest material points
    # (``step.point_field_weights``: without the equal-order mode, which is zero at the points and which the
    # default, unstabilized where the layout allows, leaves in the coefficients); "field", Σ N_a pw_a at the
    # position (the LME field)
    probe_reading: str = eqx.field(static=True, default="points")
    regions: tuple = eqx.field(static=True, default=())  # region names
    point_region: Any = eqx.field(static=True, default=None, converter=as_labels)  # (P,) index into ``regions``
    region_materials: tuple = eqx.field(static=True, default=())  # one law per region; () = ``material``
    plates: tuple = eqx.field(static=True, default=())  # rigid plates under force control (``otmjax.plates``)
    # named conditions with their own histories (``otmjax.conditions``)
    loads: tuple = eqx.field(static=True, default=())  # NamedLoad(name, history) per row of load_tractions
    load_tractions: np.ndarray | None = None  # (L, Nn, d) nodal force per unit params.load of each named load
    motions: tuple = eqx.field(static=True, default=())  # Motion s: prescribed displacements by name
    supports: tuple = eqx.field(static=True, default=(), converter=lambda v: tuple(  # reactions recorded:
        (str(name), as_labels(nodes), tuple(int(c) for c in comps)) for name, nodes, comps in v))  # (name, nodes, axes)

    def __check_init__(self):
        nn, d = self.nodes.shape
        p = self.points.shape[0]
        checks = [
            ("volumes", self.volumes.shape, (p,)),
            ("point_spacing", self.point_spacing.shape, (p,)),
            ("fixed", self.fixed.shape, (nn, d)),
            ("drained", self.drained.shape, (nn,)),
            ("traction", self.traction.shape, (nn, d)),
        ]
        for field in ("prescribed", "boundary"):
            if getattr(self, field) is not None:
                checks.append((field, getattr(self, field).shape, (nn, d)))
        for field, got, want in checks:
            if tuple(got) != want:
                raise ValueError(f"scene {self.name!r}: {field} has shape {tuple(got)}, expected {want}")
        self._check_regions(p)
        _check_plates(self)
        _check_conditions(self)
        if np.any(self.volumes <= 0):
            raise ValueError(f"scene {self.name!r}: material-point volumes must be > 0")
        if self.remap_every < 0 or self.neighbor_every < 0:
            raise ValueError("remap_every and neighbor_every must be >= 0 (0 means never)")
        lo, hi = self.nodes.min(axis=0), self.nodes.max(axis=0)
        for entry in self.probes:
            if not (isinstance(entry, tuple) and len(entry) == 2):
                raise ValueError(f"scene {self.name!r}: probes are (name, position) pairs, got {entry!r}")
            name, given = entry
            try:
                pos = np.asarray(given, dtype=float)
            except (TypeError, ValueError):
                pos = None
            if pos is None or pos.shape != (d,):
                raise ValueError(f"probe {name!r} at {given!r}: a position is {d} coordinates")
            if np.any(pos < lo - 1e-9) or np.any(pos > hi + 1e-9):
                raise ValueError(
                    f"probe {name!r} at {tuple(pos.tolist())} lies outside the domain [{lo.tolist()}, {hi.tolist()}]"
                )

    def _check_regions(self, p: int) -> None:
        if not self.regions:
            if self.point_region is not None or self.region_materials:
                raise ValueError(f"scene {self.name!r}: point_region / region_materials given without regions")
            return
        if len(set(self.regions)) != len(self.regions):
            raise ValueError(f"scene {self.name!r}: region names {list(self.regions)} repeat")
        if self.point_region is None or np.shape(self.point_region) != (p,):
            raise ValueError(f"scene {self.name!r}: point_region must give the region of each of the {p} points")
        ids = np.asarray(self.point_region)
        if ids.min() < 0 or ids.max() >= len(self.regions):
            raise ValueError(f"scene {self.name!r}: point_region holds indices outside 0..{len(self.regions) - 1}")
        empty = [r for i, r in enumerate(self.regions) if not np.any(ids == i)]
        if empty:
            raise ValueError(f"scene {self.name!r}: region(s) {empty} hold no material point")
        if self.region_materials and len(self.region_materials) != len(self.regions):
            raise ValueError(f"scene {self.name!r}: {len(self.region_materials)} region_materials for "
                             f"{len(self.regions)} regions")

    @property
    def dim(self) -> int:
        return self.nodes.shape[1]

    @property
    def n_nodes(self) -> int:
        return self.nodes.shape[0]

    @property
    def n_points(self) -> int:
        return self.points.shape[0]

    @property
    def h_min(self) -> float:
        return float(self.point_spacing.min())


# Scene fields added after state files were first written: left out of the fingerprint when unused
_ADDED_SCENE_FIELDS = ("regions", "point_region", "region_materials", "plates", "loads", "load_tractions",
                       "motions", "supports", "probe_reading")


# the value a field had in the files written before it existed, where it differs from today's default
_IMPLIED = {"probe_reading": "field"}  # the default until session 20: an older file read its probes so


def _at_default(fld, value) -> bool:
    """An added field at the value the files written before it implied (None, empty, the declared default
    or ``_IMPLIED``'s): not hashed, so those files still match; any other value is."""
    if value is None or isinstance(value, np.ndarray):
        return value is None
    return not value or value == _IMPLIED.get(fld.name, fld.default)


def _probe(entry):
    """(name, position as a tuple of floats); an entry that is not a (name, numbers) pair is kept for the
    check in ``__check_init__`` to name."""
    try:
        name, pos = entry
        return name, tuple(float(c) for c in pos)
    except (TypeError, ValueError):
        return entry


def fingerprint(scene) -> str:
    """A short hash of everything that defines ``scene``: its arrays, its static fields (material law,
    load history, probes, cadences) but t_end and snapshot_times. Two scenes with the same fingerprint
    pose the same problem."""
    digest = hashlib.sha256()
    for fld in dataclasses.fields(scene):
        if fld.name in ("t_end", "snapshot_times"):  # when a run ends and what it saves: not the problem
            continue
        value = getattr(scene, fld.name)
        if fld.name in _ADDED_SCENE_FIELDS and _at_default(fld, value):  # fingerprints of older files hold
            continue
        digest.update(fld.name.encode())
        if fld.name == "plates":  # static, but their nodes are arrays (a repr abbreviates them)
            value = repr(value) + "".join(np.asarray(p.nodes).tobytes().hex() for p in value)
        elif fld.name in ("motions", "supports"):  # their node indices too (a repr abbreviates them)
            value = repr(value) + "".join(np.asarray(x.nodes if fld.name == "motions" else x[1]).tobytes().hex()
                                          for x in value)
        elif fld.name == "point_region" and value is not None:
            value = np.asarray(value)
        if isinstance(value, np.ndarray):
            digest.update(str((value.dtype.str, value.shape)).encode())
            digest.update(np.ascontiguousarray(value).tobytes())
        else:  # a plain function's repr holds its address: drop it, or no two processes would agree
            digest.update(re.sub(r" at 0x[0-9a-f]+", "", repr(value)).encode())
    return digest.hexdigest()[:16]

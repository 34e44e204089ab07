"""A uniform rectangular plane-strain layout with its side masks and boundary integrals (2-D scenes)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..layouts import axis
from .column import _tributary


class Box(NamedTuple):
    """Nodes and points of a ``width`` × ``height`` box at uniform spacing ``h`` (numpy, m).

    ``left``, ``right``, ``base``, ``top`` are (Nn,) node masks; ``boundary`` (Nn, 2) the lumped ∮ N n dΓ
    (trapezoid rule along each side), which switches the integration-consistency correction on.
    """

    nodes: np.ndarray
    points: np.ndarray
    volumes: np.ndarray
    point_spacing: np.ndarray
    left: np.ndarray
    right: np.ndarray
    base: np.ndarray
    top: np.ndarray
    boundary: np.ndarray
    h: float

    def top_strip(self, lo: float, hi: float) -> np.ndarray:
        """(Nn,) weights ∫_lo^hi N_a dx of the top nodes over the strip lo ≤ x ≤ hi (zero elsewhere).

        ``lo`` and ``hi`` must be node positions, so the trapezoid rule on the strip's nodes is exact."""
        x = self.nodes[:, 0]
        for end in (lo, hi):
            if np.min(np.abs(x[self.top] - end)) > 1e-9 * self.h:
                raise ValueError(f"strip end x = {end:g} m is not on a node (spacing {self.h:g} m)")
        on = self.top & (x >= lo - 1e-9 * self.h) & (x <= hi + 1e-9 * self.h)
        w = np.zeros(len(x))
        w[on] = _tributary(x[on])
        return w


def box(width: float, height: float, h: float, points_per_cell: int = 1) -> Box:
    """The uniform layout of a ``width`` × ``height`` m box at spacing ``h`` (one point per cell default):
    ``scenes.mesh.grid_layout``'s sides and boundary integrals, as masks."""
    from .structured import grid_layout

    xs, ys = axis(h, length=width), axis(h, length=height)
    for name, coords, length in (("width", xs, width), ("height", ys, height)):
        if abs(coords[-1] - length) > 1e-9 * length:
            raise ValueError(f"{name} {length:g} m is not a whole number of spacings h = {h:g} m")
    lay = grid_layout(xs, ys, points_per_cell)
    sides = [lay.nodes_on(side) for side in ("left", "right", "base", "top")]
    return Box(lay.nodes, lay.points, lay.volumes, np.full(len(lay.points), float(h)), *sides, lay.boundary, float(h))

"""Fixed-capacity neighbour tables by cell (bin) search, O(N): which nodes lie within the LME cut-off.

A `CellGrid` is built once on the host from the initial node layout (static: origin, cell size ≥ radius,
grid shape, nodes per cell, capacity K) and called inside `jit` / `lax.scan`:

    grid = CellGrid.build(x_nodes, radius, x_p=x_p)
    table = grid(x_p, x_nodes)        # NeighborTable: (P, K) ids and mask, true counts, overflow flag

Nodes are sorted by cell id (argsort; cell starts by a bincount and cumsum); each point scans its 3^d neighbouring cells × `max_per_cell` candidates and
compacts those within the radius into K slots. Cell indices are clamped to the grid, which keeps the search exact
for nodes and points that leave it (clamping never separates adjacent cells) at the price of fuller
boundary cells. Overflow (more than K nodes in range, or a cell holding more than `max_per_cell`) is
flagged in the table and raised as `NeighborCapacityError` by `check` on the host: never silent.
"""

import dataclasses
import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int


class NeighborCapacityError(ValueError):
    """A neighbour table or cell grid is too small for the layout; the message names the size needed."""


class NeighborTable(eqx.Module):
    """Up to K nodes within `radius` of each point (in cell order); padded slots repeat slot 0, mask False."""

    neighbors: Int[Array, "points K"]
    mask: Bool[Array, "points K"]
    count: Int[Array, " points"]  # true number of nodes within the radius (may exceed K)
    overflow: Bool[Array, ""]  # count > K somewhere, or a cell fuller than max_per_cell
    max_in_cell: Int[Array, ""]  # nodes in the fullest cell
    radius: float = eqx.field(static=True)  # m
    max_per_cell: int = eqx.field(static=True)


class CellGrid(eqx.Module):
    """Uniform cell grid over the nodes' region; `grid(x_p, x_nodes)` is jittable and O(P + N)."""

    origin: tuple[float, ...] = eqx.field(static=True)  # m
    cell_size: float = eqx.field(static=True)  # m, >= radius so 3^d cells cover the search ball
    shape: tuple[int, ...] = eqx.field(static=True)
    max_per_cell: int = eqx.field(static=True)
    capacity: int = eqx.field(static=True)  # K
    radius: float = eqx.field(static=True)  # m

    def __check_init__(self):
        if not self.radius > 0:
            raise ValueError(f"neighbour radius must be positive, got {self.radius}")
        if self.cell_size < self.radius:
            raise ValueError(f"cell_size={self.cell_size} must be >= radius={self.radius}")
        if self.capacity < 1 or self.max_per_cell < 1:
            raise ValueError(f"capacity={self.capacity} and max_per_cell={self.max_per_cell} must be >= 1")

    @classmethod
    def build(
        cls,
        x_nodes: Float[ArrayLike, "nodes dim"],
        radius: float,
        capacity: int | None = None,
        *,
        x_p: Float[ArrayLike, "points dim"] | None = None,
        margin: float | None = None,
        slack: float = 1.5,
    ) -> "CellGrid":
        """Grid from the initial node layout (host side).

        Arguments:
            x_nodes: node positions (m). radius: search radius (m), e.g. `lme.cutoff_radius`.
            capacity: neighbour slots K; None → ceil(slack × the largest count found for the points x_p
                (or the nodes themselves when x_p is None)).
            margin: extent added around the nodes' bounding box (m), default 2 × radius.
            slack: headroom factor for the capacity and for the nodes per cell (room to deform).
        """
        x_nodes = np.asarray(x_nodes, dtype=np.float64)
        radius = float(radius)
        margin = 2.0 * radius if margin is None else float(margin)
        lo = x_nodes.min(axis=0) - margin
        size = radius * (1.0 + 1e-6)  # a hair above the radius: rounding never hides a node at distance R
        shape = tuple(int(n) for n in np.maximum(np.ceil((x_nodes.max(axis=0) + margin - lo) / size), 1))
        grid = cls(tuple(float(v) for v in lo), size, shape, 1, 1, radius)
        ids = np.asarray(grid._cell_ids(jnp.asarray(x_nodes)))
        max_per_cell = math.ceil(slack * np.bincount(ids).max())
        grid = dataclasses.replace(grid, max_per_cell=max_per_cell)
        if capacity is None:
            points = x_nodes if x_p is None else np.asarray(x_p, dtype=np.float64)
            count = int(jax.jit(grid.__call__)(jnp.asarray(points), jnp.asarray(x_nodes)).count.max())
            capacity = max(math.ceil(slack * count), 1)
        return dataclasses.replace(grid, capacity=int(capacity))

    def _cells(self, x: Float[Array, "n dim"]) -> Int[Array, "n dim"]:
        origin = jnp.asarray(self.origin, x.dtype)
        c = jnp.floor((x - origin) / self.cell_size).astype(jnp.int32)
        return jnp.clip(c, 0, jnp.asarray(self.shape, jnp.int32) - 1)

    def _linear(self, c: Int[Array, "... dim"]) -> Int[Array, "..."]:
        strides = np.cumprod((1,) + self.shape[:0:-1])[::-1].astype(np.int32)
        return jnp.sum(c * strides, axis=-1)

    def _cell_ids(self, x: Float[Array, "n dim"]) -> Int[Array, " n"]:
        return self._linear(self._cells(x))

    def __call__(
        self,
        x_p: Float[Array, "points dim"],
        x_nodes: Float[Array, "nodes dim"],
        radius: Float[ArrayLike, "*points"] | None = None,
    ) -> NeighborTable:
        """Neighbour table of the points x_p among the nodes x_nodes (both m).

        radius: per-point search radius (m), at most the grid's (not checked inside jit), e.g. the LME
        cut-off of each point's own spacing in a graded layout; None → the grid's radius."""
        n_p, d = x_p.shape
        radius = self.radius if radius is None else jnp.broadcast_to(jnp.asarray(radius, x_p.dtype), (n_p,))
        node_cell = self._cell_ids(x_nodes)
        order = jnp.argsort(node_cell).astype(jnp.int32)
        # Cell starts in the sorted order: a bincount and a cumsum (cheaper to run and compile than searchsorted).
        in_cell = jnp.zeros(math.prod(self.shape), jnp.int32).at[node_cell].add(1)
        start = jnp.cumsum(in_cell, dtype=jnp.int32) - in_cell
        x_sorted = x_nodes[order].T  # (d, N): one cell's candidates are contiguous, cache-friendly gathers

        offsets = jnp.asarray(list(itertools.product((-1, 0, 1), repeat=d)), jnp.int32)  # (3^d, d)
        cells = self._cells(x_p)[:, None, :] + offsets  # (P, 3^d, d)
        inside = jnp.all((cells >= 0) & (cells < jnp.asarray(self.shape, jnp.int32)), axis=-1)
        cell = jnp.where(inside, self._linear(cells), 0)
        slot = jnp.arange(self.max_per_cell, dtype=jnp.int32)
        valid = inside[..., None] & (slot < in_cell[cell][..., None])  # (P, 3^d, M)
        cand = jnp.minimum(start[cell][..., None] + slot, x_nodes.shape[0] - 1).reshape(n_p, -1)
        # Per component: XLA on CPU runs a (P, C, d) layout with minor axis d ~10x slower.
        dist2 = sum((x_p[:, i][:, None] - x_sorted[i][cand]) ** 2 for i in range(d))
        hit = valid.reshape(n_p, -1) & (dist2 <= (jnp.asarray(radius) ** 2)[..., None])

        # Compact the hits into K slots, in candidate order (a scatter: 10x cheaper than top_k on CPU).
        count = jnp.sum(hit, axis=1, dtype=jnp.int32)
        pos = jnp.cumsum(hit, axis=1, dtype=jnp.int32) - 1
        pos = jnp.where(hit & (pos < self.capacity), pos, self.capacity)  # out of range: dropped
        rows = jnp.broadcast_to(jnp.arange(n_p, dtype=jnp.int32)[:, None], pos.shape)
        picked = jnp.zeros((n_p, self.capacity), jnp.int32).at[rows, pos].set(cand, mode="drop")
        mask = jnp.arange(self.capacity, dtype=jnp.int32) < count[:, None]
        neighbors = order[jnp.where(mask, picked, picked[:, :1])]
        max_in_cell = jnp.max(in_cell)
        overflow = jnp.any(count > self.capacity) | (max_in_cell > self.max_per_cell)
        return NeighborTable(neighbors, mask, count, overflow, max_in_cell, self.radius, self.max_per_cell)


def check(table: NeighborTable) -> NeighborTable:
    """Host check of a table computed inside jit: raises `NeighborCapacityError` on overflow."""
    max_in_cell = int(np.max(table.max_in_cell))
    if max_in_cell > table.max_per_cell:
        raise NeighborCapacityError(
            f"cell grid too small: a cell holds {max_in_cell} nodes, more than max_per_cell="
            f"{table.max_per_cell} (nodes crowd or left the grid); rebuild the CellGrid from the current nodes"
        )
    capacity, needed = table.neighbors.shape[-1], int(np.max(table.count))
    if needed > capacity:
        raise NeighborCapacityError(
            f"neighbour capacity K={capacity} too small: a point has {needed} nodes within the cut-off "
            f"radius {table.radius:.3g} m; pass capacity>={needed}"
        )
    return table


@eqx.filter_jit
def _search(grid: CellGrid, x_p, x_nodes, radius):
    """``grid(x_p, x_nodes, radius)`` compiled once per grid (its fields are static) and array shapes."""
    return grid(x_p, x_nodes, radius)


def neighbor_table(
    x_p: Float[ArrayLike, "points dim"],
    x_nodes: Float[ArrayLike, "nodes dim"],
    radius: Float[ArrayLike, "*points"],
    capacity: int | None = None,
) -> NeighborTable:
    """Host convenience: grid, search and check in one call; capacity None → exactly the largest count.

    radius: one search radius (m) or one per point (the grid's cell size is the largest)."""
    x_p, x_nodes = jnp.asarray(x_p), jnp.asarray(x_nodes)
    grid = CellGrid.build(x_nodes, float(np.max(radius)), capacity=1, slack=1.0)
    every = 3 ** x_p.shape[-1] * grid.max_per_cell  # room for all candidates: one search finds them all
    t = _search(dataclasses.replace(grid, capacity=every), x_p, x_nodes, jnp.asarray(radius))
    need = int(t.count.max())
    capacity = need if capacity is None else int(capacity)
    keep, pad = min(capacity, every), max(capacity - every, 0)
    neighbors = jnp.concatenate([t.neighbors[:, :keep], jnp.repeat(t.neighbors[:, :1], pad, axis=1)], axis=1)
    mask = jnp.concatenate([t.mask[:, :keep], jnp.zeros((x_p.shape[0], pad), bool)], axis=1)
    overflow = t.overflow | (need > capacity)
    return check(NeighborTable(neighbors, mask, t.count, overflow, t.max_in_cell, t.radius, t.max_per_cell))

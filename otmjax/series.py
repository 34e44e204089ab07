"""Data series for calibration: their names ("z=1", "top:settlement", "plate:top:force",
"reaction:base:y"), reading them from CSV, and extracting the history a name reads from a run."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

# What a data series may read at a probe: "probe" (pw), "probe:pw", "probe:settlement" (−u along the last
# axis: downward positive), "probe:ux" / "uy" / "uz"; of a rigid plate: "plate:NAME:force" (the soil's
# force on it along its outward normal) or "plate:NAME:displacement"; of a constrained boundary:
# "reaction:NAME:x" / "y" / "z" (the soil's force on it, Result.reactions).
QUANTITIES = ("pw", "settlement", "ux", "uy", "uz")
RECORDS = {"plate": ("force", "displacement"), "reaction": ("x", "y", "z")}


def _split_series(name: str) -> tuple[str, str]:
    """(probe, quantity), or ("plate:NAME" / "reaction:NAME", quantity) for a plate's or support's series."""
    probe, _, quantity = name.rpartition(":") if ":" in name else (name, "", "pw")
    return probe, quantity


def read_series_csv(path) -> dict:
    """``{series: (times, values)}`` from a CSV file: a header ``t,<series>,...`` (series as ``calibrate``
    names them, e.g. ``z=1``, ``top:settlement``), then one row per time, times increasing; an empty cell
    leaves that series out at that time. Errors name the file, the row and the column."""
    import csv

    with open(path, newline="") as f:
        rows = [row for row in csv.reader(f) if row and any(cell.strip() for cell in row)]
    if not rows or len(rows[0]) < 2 or rows[0][0].strip().lower() not in ("t", "time", "t [s]"):
        raise ValueError(f"{path}: the first row must be a header 't,<series>,...' (e.g. t,z=1,top:settlement)")
    header = [cell.strip() for cell in rows[0]]
    columns = {name: ([], []) for name in header[1:]}
    last = -math.inf
    for i, row in enumerate(rows[1:], start=2):
        if len(row) > len(header):
            raise ValueError(f"{path}, row {i}: {len(row)} cells for {len(header)} columns")
        try:
            t = float(row[0])
        except ValueError:
            raise ValueError(f"{path}, row {i}, column t: {row[0]!r} is not a number") from None
        if not t > last:
            raise ValueError(f"{path}, row {i}: time {t!r} does not increase (previous {last!r})")
        last = t
        for name, cell in zip(header[1:], row[1:]):
            if cell.strip():
                try:
                    value = float(cell)
                except ValueError:
                    raise ValueError(f"{path}, row {i}, column {name}: {cell!r} is not a number") from None
                columns[name][0].append(t)
                columns[name][1].append(value)
    empty = [name for name, (t, _) in columns.items() if not t]
    if empty:
        raise ValueError(f"{path}: column(s) {empty} hold no value")
    return {name: (np.asarray(t), np.asarray(v)) for name, (t, v) in columns.items()}


def series(result, name: str):
    """The history a data series names (``QUANTITIES``) from a run's probe records."""
    probe, quantity = _split_series(name)
    kind, _, target = probe.partition(":")
    if kind == "plate" and target:
        return result.plates[target][quantity]
    if kind == "reaction" and target:
        return result.reactions[target][:, "xyz".index(quantity)]
    rec = result.probes[probe]
    if quantity == "pw":
        return rec["pw"]
    if quantity == "settlement":
        return -rec["u"][:, -1]
    return rec["u"][:, "xyz".index(quantity[1])]


def interpolate_history(times, values, t_data):
    """``values`` recorded at ``times`` linearly interpolated onto ``t_data`` (held at the first record
    before it: records start one step after t = 0)."""
    return jnp.interp(jnp.asarray(t_data), times, values)


def check_data(scene, data):
    """(observed {series: values}, times {series: times}) of ``data``, every name checked against the scene."""
    names = [name for name, _ in scene.probes]
    targets = {"plate": [p.name for p in scene.plates] + [m.name for m in scene.motions if m.normal],
               "reaction": [name for name, *_ in scene.supports]}
    probe_series = []
    for name in data:
        where, quantity = _split_series(name)
        kind, _, target = where.partition(":")
        if not (kind in RECORDS and target):
            probe_series.append(name)
            continue
        if target not in targets[kind]:
            raise ValueError(f"data series {name!r}: scene {scene.name!r} has no {kind} {target!r} (its {kind}s: "
                             f"{targets[kind] or 'none'})")
        valid = RECORDS[kind][:2] if kind == "plate" else RECORDS[kind][:scene.dim]
        if quantity not in valid:
            raise ValueError(f"data series {name!r}: a {kind} series reads '{kind}:NAME:quantity' with quantity one "
                             f"of {list(valid)}")
    unknown = sorted(n for n in probe_series if _split_series(n)[0] not in names)
    if unknown or not data:
        raise ValueError(f"data names probe(s) {unknown or '(none)'}; scene {scene.name!r} has probes {names}")
    bad = sorted(n for n in probe_series if _split_series(n)[1] not in QUANTITIES[:2 + scene.dim])
    if bad:
        raise ValueError(f"data series {bad}: a series reads 'probe' or 'probe:quantity' with quantity one of "
                         f"{list(QUANTITIES[:2 + scene.dim])}")
    observed, t_data = {}, {}
    for name, (t, pw) in data.items():
        t, pw = np.asarray(t, float), np.asarray(pw, float)
        if t.ndim != 1 or t.shape != pw.shape or t.size == 0:
            raise ValueError(f"data[{name!r}]: times and pw must be 1-D of the same length, got {t.shape} and {pw.shape}")
        observed[name], t_data[name] = jnp.asarray(pw), t
    return observed, t_data

"""Scene files: a problem described in TOML (``tomllib``), run by ``otmjax run FILE.toml`` and validated
by ``otmjax check FILE.toml``. Every error names the file, the table and the key, before any compute.

    material = "ehlers-eipper"              # the scene-wide law (neo-hookean, drucker-prager)
    [geometry]                              # a mesh file (gmsh .msh, VTK, ... via meshio), relative to
    mesh = "sample.msh"                     #   this file, or a box of triangles:
    box = { width = 0.25, height = 1.0, spacing = 0.0625 }   # sides left/right/base/top, body "soil"
    layers = [["clay", 0.5], ["sand", 0.5]] # box only: regions top down
    [params]                                # scene-wide Params fields
    E = 30e6
    [regions.clay]                          # a region's law and values ("k@clay" elsewhere)
    material = "neo-hookean"
    k = 1e-4
    [boundaries.top]                        # conditions by boundary name
    drained = true
    plate = { force = 1250.0, history = "ramp:0.1", tangential = "fixed" }
    [boundaries.left]
    fixed = "x"                             # also: pressure = factor (× params.load × [load] history)
    [boundaries.footing]                    #   or with its own history, and prescribed displacements [m]:
    pressure = { factor = 1.0, history = "harmonic:5" }
    # traction = { x = 0.2, history = "ramp:1" }       (a shear: x × params.load [Pa])
    # displacement = { y = -0.01, history = "ramp:1" }; plate = { displacement = 0.01, tangential = "fixed" }
    [load]
    history = "ramp:2.0"                    # "step", "ramp:T", "harmonic:f", { csv = "load.csv" },
                                            # { times = [...], values = [...] }
    [probes]
    "z=0.5" = [0.125, 0.5]
    [run]
    t_end = 1.3                             # integrator, stabilization, dt, dt_factor, record_every,
                                            # snapshot_times, remap_every, neighbor_every,
                                            # probe_reading ("points", the default, or "field")
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from . import loads, materials
from .params import Params
from .regions import REGION_FIELDS

TOP = {"title", "material", "geometry", "params", "regions", "boundaries", "load", "probes", "run"}
GEOMETRY = {"mesh", "box", "layers"}
BOX = {"width", "height", "spacing"}
BOUNDARY = {"fixed", "drained", "pressure", "traction", "plate", "displacement"}
PLATE = {"force", "displacement", "history", "tangential"}
PRESSURE = {"factor", "history"}
RUN_SIMULATE = {"t_end", "integrator", "stabilization", "dt", "dt_factor", "record_every", "snapshot_times"}
RUN_SCENE = {"remap_every", "neighbor_every", "probe_reading"}
LAWS = {"ehlers-eipper": materials.EhlersEipper, "neo-hookean": materials.NeoHookean,
        "drucker-prager": materials.DruckerPrager}


class SceneFileError(ValueError):
    """A scene file that cannot be read: ``path: [table] key: what is wrong``."""


class _Reader:
    def __init__(self, path):
        self.path = Path(path)

    def error(self, table: str, key: str | None, message: str):
        where = f"[{table}]" + (f" {key}" if key else "") if table else (key or "")
        return SceneFileError(f"{self.path}: {where}: {message}")

    def known(self, table: str, got: dict, allowed: set):
        unknown = sorted(set(got) - allowed)
        if unknown:
            raise self.error(table, unknown[0], f"unknown key; valid keys are {sorted(allowed)}")

    def number(self, table, key, value, positive=False):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(table, key, f"{value!r} is not a number")
        if positive and not value > 0:
            raise self.error(table, key, f"{value!r} must be > 0")
        return float(value)

    def history(self, table, key, spec):
        """A load history from "step", "ramp:T", {csv = path} or {times, values}."""
        try:
            if isinstance(spec, str):
                if spec == "step":
                    return loads.Step()
                kind, _, arg = spec.partition(":")
                if kind == "ramp" and arg:
                    return loads.Ramp(float(arg))
                if kind == "harmonic" and arg:  # (1 - cos 2πft)/2: from 0, peak 1 at t = 1/(2f)
                    return loads.Harmonic(float(arg))
            elif isinstance(spec, dict) and set(spec) == {"csv"}:
                return loads.Tabulated.from_csv(self.path.parent / spec["csv"])
            elif isinstance(spec, dict) and set(spec) == {"times", "values"}:
                return loads.Tabulated(tuple(float(v) for v in spec["times"]), tuple(float(v) for v in spec["values"]))
        except (ValueError, TypeError, OSError) as err:
            raise self.error(table, key, str(err)) from None
        raise self.error(table, key, f"{spec!r}: a history is \"step\", \"ramp:T\" (T in s), \"harmonic:f\" (f in Hz), "
                                     "{ csv = \"file.csv\" } "
                                     "or { times = [...], values = [...] }")

    def components(self, table, key, spec, dim, example, default_history):
        """{axis: number, ["history": history]} from a table of components and an optional history."""
        comps = set("xyz"[:dim])
        if not isinstance(spec, dict) or not set(spec) & comps:
            raise self.error(table, key, f"{spec!r}: give {{ {example}, history = \"ramp:T\" }} with one or more "
                                         f"of {sorted(comps)}")
        self.known(f"{table}.{key}", spec, comps | {"history"})
        out = {c: self.number(f"{table}.{key}", c, v) for c, v in spec.items() if c != "history"}
        if "history" in spec or default_history is not None:
            out["history"] = self.history(f"{table}.{key}", "history", spec.get("history", default_history))
        return out

    def law(self, table, key, name, dim):
        if name not in LAWS:
            raise self.error(table, key, f"unknown material {name!r}; valid ones are {sorted(LAWS)}")
        return LAWS[name](in_plane=dim == 2) if name == "drucker-prager" else LAWS[name]()


def load(path):
    """``(scene, params, run_options)`` from a scene file (``SceneFileError`` naming file, table, key)."""
    r = _Reader(path)
    try:
        with open(r.path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as err:
        raise SceneFileError(f"{r.path}: cannot be read: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise SceneFileError(f"{r.path}: not valid TOML: {err}") from None
    r.known("", doc, TOP)
    lay = _geometry(r, doc.get("geometry"))
    dim = lay.dim
    params = _params(r, doc.get("params", {}), doc.get("regions", {}))
    law = r.law("", "material", doc.get("material", "ehlers-eipper"), dim)
    region_laws = {}
    for region, table in doc.get("regions", {}).items():
        if region not in lay.regions:
            raise r.error(f"regions.{region}", None, f"the geometry has no region {region!r}; its regions are "
                          f"{sorted(lay.regions) or 'none'}")
        if "material" in table:
            region_laws[region] = r.law(f"regions.{region}", "material", table["material"], dim)
    load_table = doc.get("load", {})
    r.known("load", load_table, {"history"})
    history = r.history("load", "history", load_table.get("history", "step"))
    conditions = _boundaries(r, doc.get("boundaries", {}), lay)
    probes = _probes(r, doc.get("probes", {}), lay)
    run = _run(r, doc.get("run", {}))
    scene_opts = {k: run.pop(k) for k in list(run) if k in RUN_SCENE}
    if "snapshot_times" in run:
        scene_opts["snapshot_times"] = tuple(run["snapshot_times"])
    from .scenes.mesh import from_mesh

    try:
        scene = from_mesh(lay, name=doc.get("title", r.path.stem), material=law, materials=region_laws,
                          load_history=history, probes=probes, t_end=run["t_end"], **conditions, **scene_opts)
        from . import regions as _regions

        for region in doc.get("regions", {}):
            if region not in scene.regions:
                raise r.error(f"regions.{region}", None, f"the mesh's named cell groups {sorted(lay.regions)} do "
                              "not cover every cell exactly once, so the scene has no regions: give each cell "
                              "one group")
        _regions.check(scene, params)
        law.validate(params)
    except ValueError as err:
        if isinstance(err, SceneFileError):
            raise
        raise SceneFileError(f"{r.path}: {err}") from None
    return scene, params, run


def _geometry(r, table):
    from .scenes.mesh import mesh_layout, rectangle_mesh

    if not isinstance(table, dict):
        raise r.error("geometry", None, "missing: give mesh = \"file.msh\" or box = { width, height, spacing }")
    r.known("geometry", table, GEOMETRY)
    if ("mesh" in table) == ("box" in table):
        raise r.error("geometry", "mesh" if "mesh" in table else None, "give exactly one of mesh and box")
    try:
        if "mesh" in table:
            if "layers" in table:
                raise r.error("geometry", "layers", "layers are for a box; a mesh names its regions itself")
            mesh_path = r.path.parent / table["mesh"]
            if not mesh_path.is_file():
                raise r.error("geometry", "mesh", f"{str(mesh_path)!r} does not exist")
            return mesh_layout(mesh_path)
        box = table["box"]
        if not isinstance(box, dict):
            raise r.error("geometry", "box", "must be a table { width, height, spacing }")
        r.known("geometry.box", box, BOX)
        missing = sorted(BOX - set(box))
        if missing:
            raise r.error("geometry.box", missing[0], "missing")
        w, h, s = (r.number("geometry.box", k, box[k], positive=True) for k in ("width", "height", "spacing"))
        layers = table.get("layers", [])
        if not isinstance(layers, list) or not all(isinstance(x, list) and len(x) == 2 and isinstance(x[0], str)
                                                   for x in layers):
            raise r.error("geometry", "layers", "must be [[name, thickness], ...] top down")
        return mesh_layout(rectangle_mesh(w, h, s, [(n, r.number("geometry", "layers", t, positive=True))
                                                    for n, t in layers]))
    except SceneFileError:
        raise
    except ValueError as err:
        raise r.error("geometry", "mesh" if "mesh" in table else "box", str(err)) from None


def _params(r, table, regions):
    from .params import field_names

    r.known("params", table, set(field_names()))
    values = {k: r.number("params", k, v) for k, v in table.items()}
    per_region = {}
    for region, t in regions.items():
        if not isinstance(t, dict):
            raise r.error("regions", region, "must be a table of a region's material and values")
        r.known(f"regions.{region}", t, set(REGION_FIELDS) | {"material"})
        per_region[region] = {k: r.number(f"regions.{region}", k, v) for k, v in t.items() if k != "material"}
    try:
        return Params(**values, regions=per_region)
    except ValueError as err:
        name = str(err).split()[1] if str(err).startswith("parameter ") else None
        table_name = "params"
        if name and "@" in name:
            field, region = name.split("@")
            table_name, name = f"regions.{region}", field
        raise r.error(table_name, name, str(err)) from None


def _boundaries(r, table, lay):
    from .scenes.mesh import _plate

    fixed, drained, pressure, plates, axes, displacement, traction = {}, [], {}, {}, {}, {}, {}
    for name, conditions in table.items():
        where = f"boundaries.{name}"
        if not isinstance(conditions, dict):
            raise r.error("boundaries", name, "must be a table of conditions")
        r.known(where, conditions, BOUNDARY)
        if name not in lay.facets:
            what = "names facets inside the mesh (an interface)" if name in lay.interfaces else "names no facet"
            raise r.error(where, None, f"{what}; the boundaries are {sorted(lay.facets)}")
        if "fixed" in conditions:
            comps = conditions["fixed"]
            if not (isinstance(comps, str) and comps and set(comps) <= set("xyz"[:lay.dim])):
                raise r.error(where, "fixed", f"{comps!r}: name the components to fix with {'xyz'[:lay.dim]!r} "
                              "letters, e.g. \"x\"")
            fixed[name] = comps
        if not isinstance(conditions.get("drained", False), bool):
            raise r.error(where, "drained", f"{conditions['drained']!r} must be true or false")
        if conditions.get("drained", False):
            drained.append(name)
        if "pressure" in conditions:
            spec = conditions["pressure"]
            if isinstance(spec, dict):  # its own history
                r.known(f"{where}.pressure", spec, PRESSURE)
                pressure[name] = {"factor": r.number(f"{where}.pressure", "factor", spec.get("factor", 1.0)),
                                  "history": r.history(f"{where}.pressure", "history", spec.get("history", "step"))}
            else:
                pressure[name] = r.number(where, "pressure", spec)
        if "traction" in conditions:  # × params.load [Pa]; the scene's history unless it has its own
            traction[name] = r.components(where, "traction", conditions["traction"], lay.dim, "x = factor", None)
        if "displacement" in conditions:  # [m]
            displacement[name] = r.components(where, "displacement", conditions["displacement"], lay.dim,
                                              "y = metres", "ramp:1")
            for c in displacement[name]:
                if c in conditions.get("fixed", ""):
                    raise r.error(where, "displacement", f"{c} is both fixed and prescribed on {name!r}: one "
                                  "condition per component")
        if "plate" in conditions:
            spec = conditions["plate"]
            if not isinstance(spec, dict):
                raise r.error(where, "plate", "must be a table { force or displacement, history, tangential }")
            r.known(f"{where}.plate", spec, PLATE)
            if "force" in spec and "displacement" in spec:
                raise r.error(f"{where}.plate", "displacement", "give either force (force control) or displacement "
                              "(displacement control), not both")
            if "force" not in spec and "displacement" not in spec:
                raise r.error(f"{where}.plate", "force", "missing: give force (force control) [N/m in 2-D, N in "
                              "3-D] or displacement (displacement control) [m into the soil]")
            if spec.get("tangential", "free") not in ("free", "fixed"):
                raise r.error(f"{where}.plate", "tangential", f"{spec['tangential']!r} must be \"free\" or \"fixed\"")
            control = "force" if "force" in spec else "displacement"
            plates[name] = {control: r.number(f"{where}.plate", control, spec[control]),
                            "history": r.history(f"{where}.plate", "history",
                                                 spec.get("history", "step" if control == "force" else "ramp:1")),
                            "tangential": spec.get("tangential", "free")}
            try:
                axes[name] = _plate(lay, name, plates[name]).normal[1]  # its normal along an axis
            except ValueError as err:
                raise r.error(where, "plate", str(err)) from None
            for other in ("pressure", "traction", "displacement"):
                if other in conditions:
                    raise r.error(where, "plate", f"a plate and a {other} on one boundary: the plate carries the "
                                  "load" if other != "displacement" else "a plate and a prescribed displacement on one "
                                  "boundary contradict each other: the plate's motion is its own")
    # a plate's normal component fixed on any of its nodes (by this or another boundary) contradicts it
    for name, axis in axes.items():
        on = lay.nodes_on(name)
        for other, comps in fixed.items():
            if axis in comps and (lay.nodes_on(other) & on).any():
                where = f"boundaries.{name}" if other == name else f"boundaries.{other}"
                raise r.error(where, "fixed", f"fixes {axis} on nodes of the plate on {name!r}, which moves along "
                              f"{axis}: a plate and a fixed or prescribed component contradict each other")
    return {"fixed": fixed, "drained": tuple(drained), "pressure": pressure, "plates": plates,
            "displacement": displacement, "traction": traction}


def _run(r, table):
    """The [run] table, checked: names of integrators and stabilizations, positive numbers."""
    from . import integrators, stabilization

    if not isinstance(table, dict):
        raise r.error("run", None, "must be a table")
    run = dict(table)
    r.known("run", run, RUN_SIMULATE | RUN_SCENE)
    if "t_end" not in run:
        raise r.error("run", "t_end", "missing: the simulated time [s]")
    for key in ("t_end", "dt", "dt_factor"):
        if key in run:
            run[key] = r.number("run", key, run[key], positive=True)
    for key in ("record_every", "remap_every", "neighbor_every"):
        if key in run:
            value = run[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < (1 if key == "record_every" else 0):
                raise r.error("run", key, f"{value!r} must be a whole number >= {1 if key == 'record_every' else 0}")
    for key, registry in (("integrator", integrators), ("stabilization", stabilization)):
        if key in run:
            try:
                if run[key] != stabilization.AUTO:  # chosen per scene when it runs
                    registry.get(run[key])
            except (ValueError, TypeError) as err:
                raise r.error("run", key, str(err)) from None
    if "probe_reading" in run:
        from .step import check_reading

        try:
            check_reading(run["probe_reading"])
        except ValueError as err:
            raise r.error("run", "probe_reading", str(err)) from None
    if "snapshot_times" in run:
        if not isinstance(run["snapshot_times"], list):
            raise r.error("run", "snapshot_times", "must be a list of times [s]")
        run["snapshot_times"] = [r.number("run", "snapshot_times", v) for v in run["snapshot_times"]]
    return run


def _probes(r, table, lay):
    out = []
    for name, pos in table.items():
        if not (isinstance(pos, list) and len(pos) == lay.dim):
            raise r.error("probes", name, f"{pos!r} must be a position of {lay.dim} numbers")
        point = tuple(r.number("probes", name, v) for v in pos)
        lo, hi = lay.nodes.min(axis=0), lay.nodes.max(axis=0)
        if any(p < a - 1e-9 or p > b + 1e-9 for p, a, b in zip(point, lo, hi)):
            raise r.error("probes", name, f"{list(point)} lies outside the geometry [{lo.tolist()}, {hi.tolist()}]")
        out.append((name, point))
    return tuple(out)


def describe(scene, params, run) -> str:
    """What ``otmjax check`` prints for a valid file."""
    from .timestep import critical_time_step

    lines = [f"{scene.name}: {scene.n_nodes} nodes, {scene.n_points} material points, {scene.dim}-D",
             (f"  regions: {list(scene.regions) or 'one'}; plates: {[p.name for p in scene.plates] or 'none'}; "
             f"probes: {[n for n, _ in scene.probes] or 'none'}"),
             f"  t_end {run['t_end']:g} s; CFL bound h/Vc = {critical_time_step(scene, params):.4g} s"]
    return "\n".join(lines)

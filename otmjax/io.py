"""HDF5 output of a ``Result`` (layout documented in the README) and its reader; XDMF beside it for
ParaView; the full ``State`` to HDF5 and back for restarts."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from . import __version__
from .saveat import leaf_names
from .scene import fingerprint as scene_fingerprint


class OutputPathError(ValueError):
    """An output path that cannot be written (missing or read-only folder, an existing file kept)."""


def check_output(path, *, overwrite: bool = False, what: str = "output") -> Path:
    """``path`` as a Path if a file can be written there, else ``OutputPathError`` naming it.

    Checked before a run's first step so that nothing computed is lost on a bad path: the folder must
    exist and be writable, the path must not be a folder, and an existing file is kept unless
    ``overwrite``.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise OutputPathError(f"{what} {str(path)!r} is a folder; name a file")
    if not folder.is_dir():
        raise OutputPathError(f"{what} {str(path)!r}: the folder {str(folder)!r} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputPathError(f"{what} {str(path)!r}: the folder {str(folder)!r} is not writable")
    if path.exists() and not overwrite:
        raise OutputPathError(f"{what} {str(path)!r} exists; it is kept (pass --force, or overwrite=True, "
                              "to replace it)")
    return path


@contextlib.contextmanager
def atomic_path(path, *, overwrite: bool = False, what: str = "output"):
    """A temporary path beside ``path`` that becomes ``path`` when the block ends without error: a crash
    or Ctrl-C while writing never leaves a half-written file, nor destroys the one that was there."""
    path = check_output(path, overwrite=overwrite, what=what)
    tmp = path.with_name(f".partial-{os.getpid()}-{path.name}")  # same suffix: writers infer the format from it
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_h5(path, result, *, params=None, scene=None, overwrite: bool = False) -> None:
    """Write ``result`` to ``path``: root attributes, /time, /probes/<name>/{pw,u}, /snapshots/<i>/.

    ``params`` and ``scene`` add the parameter values and the load description (kind, amplitude, t0).
    A diverged or interrupted run is written all the same, with the root attribute ``diverged_at`` or
    ``interrupted`` (JSON) and ``report`` set. An existing file is kept (``OutputPathError``) unless
    ``overwrite``; the file appears whole or not at all.
    """
    with atomic_path(path, overwrite=overwrite) as tmp:
        _write_h5(tmp, result, params, scene)


def _write_h5(path, result, params, scene) -> None:
    from .loads import describe

    info = result.info
    with h5py.File(path, "w") as f:
        f.attrs["scene"] = info["scene"]
        f.attrs["version"] = __version__
        for key in ("dt", "n_steps", "steps_run", "t_start", "first_step", "wall_time_s", "integrator",
                    "stabilization"):
            f.attrs[key] = info[key]
        if info.get("stabilization_choice"):
            f.attrs["stabilization_choice"] = info["stabilization_choice"]
        if params is not None:
            f.attrs["params"] = json.dumps(params.as_dict())
        if scene is not None:
            load = dict(describe(scene.load_history))
            load["amplitude"] = float(params.load) if params is not None else None
            f.attrs["load"] = json.dumps(load)
        for key in ("diverged_at", "interrupted"):
            if info.get(key) is not None:
                f.attrs[key] = json.dumps(info[key])
        if info.get("report"):
            f.attrs["report"] = info["report"]
        if info.get("record_every", 1) != 1:
            f.attrs["record_every"] = info["record_every"]
        f["time"] = np.asarray(result.times)
        for name, rec in result.probes.items():
            g = f.create_group(f"probes/{name}")
            g["pw"] = np.asarray(rec["pw"])
            g["u"] = np.asarray(rec["u"])
        saved = getattr(result, "saved", ())
        for key, leaf in zip(leaf_names(saved), jax.tree_util.tree_leaves(saved), strict=True):
            f[f"saved/{key}"] = np.asarray(leaf)  # SaveAt(fn=...): one row per /time
        for name, rec in getattr(result, "plates", {}).items():  # rigid plates: one row per /time
            for key, values in rec.items():
                f[f"plates/{name}/{key}"] = np.asarray(values)
        for name, values in getattr(result, "reactions", {}).items():  # (n, d) per named support
            f[f"reactions/{name}"] = np.asarray(values)
        for i, snap in enumerate(result.snapshots):
            for where in ("nodes", "points"):  # vertex ids for write_xdmf, which then only reads this file
                ids = f"xdmf/polyvertex_{len(snap[where + '_x'])}"
                if ids not in f:
                    f[ids] = np.arange(len(snap[where + "_x"]), dtype=np.int32)
            g = f.create_group(f"snapshots/{i}")
            g.attrs["t"] = snap["t"]
            for key, value in snap.items():
                if key != "t":
                    where, what = key.split("_", 1)
                    g[f"{where}/{what}"] = value


@dataclass
class H5Result:
    """What ``read_h5`` returns: attributes (params/load/diverged_at decoded from JSON), arrays."""

    attrs: dict
    time: np.ndarray
    probes: dict = field(default_factory=dict)
    snapshots: list = field(default_factory=list)
    saved: dict = field(default_factory=dict)  # /saved/<name>: what SaveAt(fn=...) recorded, one row per time
    plates: dict = field(default_factory=dict)  # /plates/<name>/{displacement,force}, one row per time
    reactions: dict = field(default_factory=dict)  # /reactions/<name>: (n, d), one row per time


def _open(path, mode="r"):
    """``h5py.File(path, mode)``, with a ValueError naming the path when it is missing or not HDF5."""
    if not Path(path).is_file():
        raise ValueError(f"{str(path)!r} does not exist (or is not a file)")
    try:
        return h5py.File(path, mode)
    except OSError as err:
        raise ValueError(f"{str(path)!r} is not a readable HDF5 file (truncated or corrupt?): {err}") from None


def read_h5(path) -> H5Result:
    """Read a file written by ``write_h5``."""
    with _open(path) as f:
        if f.attrs.get("kind") == "otmjax-state":
            raise ValueError(f"{str(path)!r} is an otmjax state file (save_state), not a run's records "
                             "(write_h5 / otmjax run --out); load it with otmjax.io.load_state")
        if "time" not in f:
            raise ValueError(f"{str(path)!r} has no /time dataset: it is not a file written by otmjax.io.write_h5")
        attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
        for key in ("params", "load", "diverged_at", "interrupted"):
            if key in attrs:
                attrs[key] = json.loads(attrs[key])
        probes = {name: {k: g[k][()] for k in g} for name, g in f.get("probes", {}).items()}
        plates = {name: {k: g[k][()] for k in g} for name, g in f.get("plates", {}).items()}
        reactions = {name: d[()] for name, d in f.get("reactions", {}).items()}
        saved = {}
        if "saved" in f:
            f["saved"].visititems(lambda name, obj: saved.update({name: obj[()]}) if isinstance(obj, h5py.Dataset)
                                  else None)
        snaps = []
        for i in sorted(f.get("snapshots", {}), key=int):
            g = f["snapshots"][i]
            snap = {"t": float(g.attrs["t"])}
            for where in g:
                for what in g[where]:
                    snap[f"{where}_{what}"] = g[where][what][()]
            snaps.append(snap)
        return H5Result(attrs, f["time"][()], probes, snaps, saved, plates, reactions)


def write_xdmf(h5_path, xdmf_path=None, *, overwrite: bool = False) -> dict:
    """Write the snapshots of a ``write_h5`` file as XDMF 3 for ParaView and ``meshio``: the material points
    at ``xdmf_path`` (default: ``h5_path`` with suffix .xdmf) and the nodes beside it (``<stem>.nodes.xdmf``).

    Each file holds one temporal collection (``meshio.xdmf.TimeSeriesReader`` reads it; ``meshio.read``
    reads single meshes, not time series) of Polyvertex grids, one per snapshot, with every dataset of
    /snapshots/<i>/<points|nodes>/ as a named attribute (1 column: Scalar, d columns: Vector), the
    positions ``x`` among them (the geometry moves; meshio keeps the first grid's). 2-D positions use
    geometry type XY (ParaView sets z = 0). The HDF5 file is only read: the vertex ids are those
    ``write_h5`` stored (/xdmf/polyvertex_<n>), inline for older files. Returns ``{"points": path,
    "nodes": path}``; existing XDMF files are kept (``OutputPathError``) unless ``overwrite``."""
    h5_path = Path(h5_path)
    paths = {"points": h5_path.with_suffix(".xdmf") if xdmf_path is None else Path(xdmf_path)}
    paths["nodes"] = paths["points"].with_suffix(".nodes.xdmf")
    for path in paths.values():
        check_output(path, overwrite=overwrite, what="XDMF file")
    with _open(h5_path) as f:
        if "snapshots" not in f:
            raise ValueError(f"{str(h5_path)!r} has no /snapshots: it is not a run written by otmjax.io.write_h5")
        trees = {where: _xdmf_tree(f, where, os.path.relpath(h5_path.resolve(), path.resolve().parent))
                 for where, path in paths.items()}
    for where, path in paths.items():
        with atomic_path(path, overwrite=overwrite, what="XDMF file") as tmp:
            trees[where].write(tmp, encoding="utf-8", xml_declaration=True)
    return paths


def _xdmf_tree(f, where: str, ref: str) -> ET.ElementTree:
    """The XDMF tree of the ``where`` ("points" or "nodes") snapshots of the open ``write_h5`` file ``f``."""
    root = ET.Element("Xdmf", Version="3.0")
    series = ET.SubElement(ET.SubElement(root, "Domain"), "Grid", Name=where, GridType="Collection",
                           CollectionType="Temporal")
    for i in sorted(f["snapshots"], key=int):
        g = f["snapshots"][i]
        x = g[where]["x"]
        t = float(g.attrs["t"])
        grid = ET.SubElement(series, "Grid", Name=f"{where} t={t:.6g}", GridType="Uniform")
        ET.SubElement(grid, "Time", Value=repr(t))
        topology = ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(x.shape[0]),
                                 NodesPerElement="1")
        ids = f.get(f"xdmf/polyvertex_{x.shape[0]}")
        if ids is None:  # a file from before write_h5 stored them
            item = ET.SubElement(topology, "DataItem", Dimensions=str(x.shape[0]), NumberType="Int",
                                 Precision="4", Format="XML")
            item.text = " ".join(map(str, range(x.shape[0])))
        else:
            _data_item(topology, ids, ref)
        geometry = ET.SubElement(grid, "Geometry", GeometryType="XYZ" if x.shape[1] == 3 else "XY")
        _data_item(geometry, x, ref)
        for name, data in g[where].items():
            kind = {1: "Scalar", 2: "Vector"}.get(data.ndim, "Tensor" if data.shape[1:] == (3, 3) else "Matrix")
            _data_item(ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center="Node"), data, ref)
    ET.indent(root)
    return ET.ElementTree(root)


def _data_item(parent, dataset, h5_ref):
    kind = {"f": "Float", "i": "Int", "u": "UInt", "b": "UChar"}[dataset.dtype.kind]
    item = ET.SubElement(parent, "DataItem", Dimensions=" ".join(map(str, dataset.shape)), NumberType=kind,
                         Precision=str(dataset.dtype.itemsize), Format="HDF")
    item.text = f"{h5_ref}:{dataset.name}"


def save_state(path, state, *, scene_name: str | None = None, params=None, info=None, scene=None,
               dt=None, overwrite: bool = False) -> None:
    """Write every leaf of ``state`` (a ``State``, material history included) to ``path`` for a restart.

    Layout: /state/<field> datasets; pytree nodes (the history module, tuples) are groups with a ``type``
    attribute. Root attributes: ``kind = "otmjax-state"``, ``scene``, ``version``, ``t``, ``step``,
    ``dtype`` and, when given, ``params`` and ``info`` (JSON), ``fingerprint`` (of ``scene``) and ``dt``
    (default ``info["dt"]``): ``load_checkpoint`` checks the first three and restores dt on resume.
    An existing file is kept (``OutputPathError``) unless ``overwrite``.
    """
    if scene_name is None and scene is None:
        raise ValueError("save_state needs scene= (or scene_name=) to record which scene the state belongs to")
    dt = dt if dt is not None else (info or {}).get("dt")
    with atomic_path(path, overwrite=overwrite, what="state file") as tmp, h5py.File(tmp, "w") as f:
        f.attrs["kind"] = "otmjax-state"
        f.attrs["scene"] = scene_name if scene_name is not None else scene.name
        f.attrs["version"] = __version__
        f.attrs["t"] = float(state.t)
        f.attrs["step"] = int(state.step)
        f.attrs["dtype"] = np.dtype(state.x.dtype).name
        if scene is not None:
            f.attrs["fingerprint"] = scene_fingerprint(scene)
        if dt is not None:
            f.attrs["dt"] = float(dt)
        if params is not None:
            f.attrs["params"] = json.dumps(params.as_dict())
        if info is not None:
            f.attrs["info"] = json.dumps(info, default=str)
        _write_tree(f, "state", state)


def load_state(path):
    """The ``State`` written by ``save_state``, leaves as JAX arrays of their saved dtypes."""
    return load_checkpoint(path).state


@dataclass(frozen=True)
class Checkpoint:
    """A saved ``State`` with what it was computed with; ``simulate(initial_state=checkpoint)`` checks that
    the scene, params and dtype match (``check``) and restores dt."""

    path: str
    state: object
    scene: str
    fingerprint: str | None
    params: dict | None
    dtype: str
    dt: float | None

    def check(self, scene, params, dtype, *, allow_changes=False) -> None:
        """ValueError listing every difference between this checkpoint and (scene, params, dtype), unless
        ``allow_changes`` is True or names them (``"scene"``, ``"dtype"``, Params field names)."""
        if isinstance(allow_changes, str):
            allow_changes = (allow_changes,)
        allowed = set() if not allow_changes else ({"*"} if allow_changes is True else set(allow_changes))
        diffs = []
        fp = scene_fingerprint(scene)
        other = self.scene != scene.name or (self.fingerprint is not None and self.fingerprint != fp)
        if other and not allowed & {"*", "scene"}:
            diffs.append(f"scene: {self.scene!r} (fingerprint {self.fingerprint}) in the file, {scene.name!r} "
                         f"(fingerprint {fp}) now")
        saved_params = self.params or {}
        names = list(saved_params) + [n for n in (params.names() if saved_params else []) if n not in saved_params]
        for name in names:  # the file's names, and region values set since ("k@clay")
            if allowed & {"*", name}:
                continue
            try:
                value = params.get(name)
            except ValueError:
                diffs.append(f"{name}: {saved_params[name]!r} in the file, not a parameter of this otmjax")
                continue
            try:
                now = float(value)
            except (TypeError, jax.errors.ConcretizationTypeError):  # traced: its value is not on the host
                continue
            if name not in saved_params:
                diffs.append(f"{name}: not in the file, {now!r} now")
                continue
            saved = saved_params[name]
            # a float32 run holds its params in float32: equal when they round to the same value
            rtol = 4 * max(np.finfo(np.asarray(value).dtype).eps, np.finfo(self.dtype).eps)
            if not np.isclose(now, saved, rtol=rtol, atol=0.0, equal_nan=True):
                diffs.append(f"{name}: {saved!r} in the file, {now!r} now")
        if dtype is not None and np.dtype(dtype).name != self.dtype and not allowed & {"*", "dtype"}:
            diffs.append(f"dtype: {self.dtype} in the file, {np.dtype(dtype).name} now")
        if diffs:
            raise ValueError(f"state file {self.path!r} does not match this run: " + "; ".join(diffs)
                             + ". Pass allow_changes=True (or the names) to resume with deliberate changes")


def load_checkpoint(path) -> Checkpoint:
    """A ``Checkpoint`` from a file written by ``save_state`` (ValueError naming the path for anything else)."""
    with _open(path) as f:
        if f.attrs.get("kind") != "otmjax-state":
            raise ValueError(f"{path} is not an otmjax state file (written by otmjax.io.save_state)")
        if "state" not in f:
            raise ValueError(f"{str(path)!r} has no /state group: truncated or not written by save_state")
        state = _read_tree(f["state"])
        attrs = f.attrs
        return Checkpoint(
            path=str(path), state=state, scene=str(attrs["scene"]),
            fingerprint=str(attrs["fingerprint"]) if "fingerprint" in attrs else None,
            params=json.loads(attrs["params"]) if "params" in attrs else None,
            dtype=str(attrs["dtype"]) if "dtype" in attrs else np.dtype(state.x.dtype).name,
            dt=float(attrs["dt"]) if "dt" in attrs else None,
        )


def _write_tree(parent, name, value):
    if dataclasses.is_dataclass(value):  # State, material histories (eqx.Module)
        g = parent.create_group(name)
        g.attrs["type"] = f"{type(value).__module__}:{type(value).__qualname__}"
        for fld in dataclasses.fields(value):
            _write_tree(g, fld.name, getattr(value, fld.name))
    elif isinstance(value, (tuple, list)):
        g = parent.create_group(name)
        g.attrs["type"] = type(value).__name__
        for i, item in enumerate(value):
            _write_tree(g, str(i), item)
    else:
        parent[name] = np.asarray(value)


_ADDED_LEAVES = {"status": 0, "failed_step": -1}  # State leaves newer than the format: their value at rest


def _read_tree(node):
    if isinstance(node, h5py.Dataset):
        return jnp.asarray(node[()])
    kind = node.attrs["type"]
    if kind in ("tuple", "list"):
        items = [_read_tree(node[str(i)]) for i in range(len(node))]
        return tuple(items) if kind == "tuple" else items
    module, qualname = kind.split(":")
    if module.split(".")[0] != "otmjax":
        raise ValueError(f"state file names the class {kind}, outside otmjax: refusing to import it")
    cls = getattr(importlib.import_module(module), qualname)
    obj = object.__new__(cls)  # as a pytree unflatten does: no __init__, fields set directly
    for fld in dataclasses.fields(cls):
        if fld.name in _ADDED_LEAVES and fld.name not in node:  # a state saved before the leaf existed
            object.__setattr__(obj, fld.name, jnp.asarray(_ADDED_LEAVES[fld.name], jnp.int32))
            continue
        if fld.name not in node:
            raise ValueError(f"state file has no {node.name}/{fld.name}: it was written by an older otmjax "
                             f"(version {node.file.attrs.get('version', '?')}); run the scene again from rest")
        object.__setattr__(obj, fld.name, _read_tree(node[fld.name]))
    return obj

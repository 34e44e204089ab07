"""HDF5 output of a ``Result`` (layout documented in the README) and its reader; XDMF beside it for
ParaView; the full ``State`` to HDF5 and back for restarts."""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

import h5py
import jax.numpy as jnp
import numpy as np

from . import __version__


def write_h5(path, result, *, params=None, scene=None) -> None:
    """Write ``result`` to ``path``: root attributes, /time, /probes/<name>/{pw,u}, /snapshots/<i>/.

    ``params`` and ``scene`` add the parameter values and the load description (kind, amplitude, t0).
    A diverged run is written all the same, with the root attribute ``diverged_at`` (JSON) set.
    """
    from .loads import describe

    info = result.info
    with h5py.File(path, "w") as f:
        f.attrs["scene"] = info["scene"]
        f.attrs["version"] = __version__
        for key in ("dt", "n_steps", "steps_run", "t_start", "first_step", "wall_time_s", "integrator",
                    "stabilization"):
            f.attrs[key] = info[key]
        if params is not None:
            f.attrs["params"] = json.dumps(params.as_dict())
        if scene is not None:
            load = dict(describe(scene.load_history))
            load["amplitude"] = float(params.load) if params is not None else None
            f.attrs["load"] = json.dumps(load)
        if info.get("diverged_at") is not None:
            f.attrs["diverged_at"] = json.dumps(info["diverged_at"])
            f.attrs["report"] = info["report"]
        f["time"] = np.asarray(result.times)
        for name, rec in result.probes.items():
            g = f.create_group(f"probes/{name}")
            g["pw"] = np.asarray(rec["pw"])
            g["u"] = np.asarray(rec["u"])
        for i, snap in enumerate(result.snapshots):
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


def read_h5(path) -> H5Result:
    """Read a file written by ``write_h5``."""
    with h5py.File(path, "r") as f:
        attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
        for key in ("params", "load", "diverged_at"):
            if key in attrs:
                attrs[key] = json.loads(attrs[key])
        probes = {name: {k: g[k][()] for k in g} for name, g in f.get("probes", {}).items()}
        snaps = []
        for i in sorted(f.get("snapshots", {}), key=int):
            g = f["snapshots"][i]
            snap = {"t": float(g.attrs["t"])}
            for where in g:
                for what in g[where]:
                    snap[f"{where}_{what}"] = g[where][what][()]
            snaps.append(snap)
        return H5Result(attrs, f["time"][()], probes, snaps)


def write_xdmf(h5_path, xdmf_path=None) -> Path:
    """Write an XDMF 3 file (default: ``h5_path`` with suffix .xdmf) that lets ParaView open the snapshots
    of a ``write_h5`` file: two temporal collections, ``points`` and ``nodes``, each a Polyvertex grid per
    snapshot with every dataset of /snapshots/<i>/<points|nodes>/ but ``x`` as an attribute (1 column:
    Scalar, d columns: Vector). 2-D positions use geometry type XY (ParaView sets z = 0). The vertex ids
    0..n-1 are added to the HDF5 file as /xdmf/polyvertex_<n> (readers differ on implied connectivity)."""
    h5_path = Path(h5_path)
    xdmf_path = h5_path.with_suffix(".xdmf") if xdmf_path is None else Path(xdmf_path)
    ref = os.path.relpath(h5_path.resolve(), xdmf_path.resolve().parent)
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    with h5py.File(h5_path, "a") as f:
        snaps = sorted(f.get("snapshots", {}), key=int)
        for where in ("points", "nodes"):
            series = ET.SubElement(domain, "Grid", Name=where, GridType="Collection",
                                   CollectionType="Temporal")
            for i in snaps:
                g = f["snapshots"][i]
                x = g[where]["x"]
                grid = ET.SubElement(series, "Grid", Name=f"{where} {i}", GridType="Uniform")
                ET.SubElement(grid, "Time", Value=repr(float(g.attrs["t"])))
                topology = ET.SubElement(grid, "Topology", TopologyType="Polyvertex",
                                         NumberOfElements=str(x.shape[0]), NodesPerElement="1")
                ids = f"xdmf/polyvertex_{x.shape[0]}"
                if ids not in f:
                    f[ids] = np.arange(x.shape[0], dtype=np.int32)
                _data_item(topology, f[ids], ref)
                geometry = ET.SubElement(grid, "Geometry", GeometryType="XYZ" if x.shape[1] == 3 else "XY")
                _data_item(geometry, x, ref)
                for name, data in g[where].items():
                    if name != "x":
                        kind = "Scalar" if data.ndim == 1 else "Vector"
                        attr = ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center="Node")
                        _data_item(attr, data, ref)
    ET.indent(root)
    ET.ElementTree(root).write(xdmf_path, encoding="utf-8", xml_declaration=True)
    return xdmf_path


def _data_item(parent, dataset, h5_ref):
    kind = {"f": "Float", "i": "Int", "u": "UInt", "b": "UChar"}[dataset.dtype.kind]
    item = ET.SubElement(parent, "DataItem", Dimensions=" ".join(map(str, dataset.shape)), NumberType=kind,
                         Precision=str(dataset.dtype.itemsize), Format="HDF")
    item.text = f"{h5_ref}:{dataset.name}"


def save_state(path, state, *, scene_name: str, params=None, info=None) -> None:
    """Write every leaf of ``state`` (a ``State``, material history included) to ``path`` for a restart.

    Layout: /state/<field> datasets; pytree nodes (the history module, tuples) are groups with a ``type``
    attribute. Root attributes: ``kind = "otmjax-state"``, ``scene``, ``version``, ``t``, ``step`` and, when
    given, ``params`` and ``info`` (JSON)."""
    with h5py.File(path, "w") as f:
        f.attrs["kind"] = "otmjax-state"
        f.attrs["scene"] = scene_name
        f.attrs["version"] = __version__
        f.attrs["t"] = float(state.t)
        f.attrs["step"] = int(state.step)
        if params is not None:
            f.attrs["params"] = json.dumps(params.as_dict())
        if info is not None:
            f.attrs["info"] = json.dumps(info, default=str)
        _write_tree(f, "state", state)


def load_state(path):
    """The ``State`` written by ``save_state``, leaves as JAX arrays of their saved dtypes."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("kind") != "otmjax-state":
            raise ValueError(f"{path} is not an otmjax state file (written by otmjax.io.save_state)")
        return _read_tree(f["state"])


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
        if fld.name not in node:
            raise ValueError(f"state file has no {node.name}/{fld.name}: it was written by an older otmjax "
                             f"(version {node.file.attrs.get('version', '?')}); run the scene again from rest")
        object.__setattr__(obj, fld.name, _read_tree(node[fld.name]))
    return obj

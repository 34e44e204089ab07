"""Scenes: functions of a few arguments returning ``(scene, params)``; ``get(name, **overrides)``."""

from __future__ import annotations

import dataclasses
import inspect
import math
import numbers

import numpy as np

from ..params import field_names
from ..scene import Scene
from .column import (
    column,
    consolidation,
    oedometer,
    oedometer_column,
    profile_metrics,
    terzaghi,
    terzaghi_reference,
)
from .mesh import MeshLayout, from_mesh, mesh_layout
from .strip_footing import footing, strip_footing
from .vertical_cut import cut, vertical_cut
from .wave_pulse import pulse, wave_pulse

SCENES = {
    "consolidation": consolidation,
    "terzaghi": terzaghi,
    "oedometer": oedometer,
    "strip-footing": footing,
    "wave-pulse": pulse,
    "vertical-cut": cut,
}


# each scene's layout builder: its keyword options (and, where it takes **scene_options, Scene's fields)
LAYOUTS = {
    "consolidation": column,
    "terzaghi": column,
    "oedometer": oedometer_column,
    "strip-footing": strip_footing,
    "wave-pulse": wave_pulse,
    "vertical-cut": vertical_cut,
}

# the Scene configuration fields a layout with **scene_options passes through (unless it sets one itself)
SCENE_OPTIONS = ("material", "load_history", "gravity", "probes", "snapshot_times", "t_end", "remap_every",
                 "neighbor_every", "capacity", "capacity_slack", "lme_tol0", "profile_x")


def options(name: str) -> dict:
    """The options ``get(name, ...)`` takes besides Params fields, with their defaults (``inspect.Parameter
    .empty`` where the builder has none)."""
    _builder(name)
    params = inspect.signature(LAYOUTS[name]).parameters
    opts = {k: p.default for k, p in params.items() if k != "params" and p.kind is p.KEYWORD_ONLY}
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        opts.update({f.name: f.default for f in dataclasses.fields(Scene) if f.name in SCENE_OPTIONS
                     and f.name not in opts})
    return opts


def _builder(name):
    try:
        return SCENES[name]
    except KeyError:
        raise ValueError(f"unknown scene {name!r}; valid names are {sorted(SCENES)}") from None


def _number(what: str, value, integral: bool = False):
    """``value`` as a float (or int), else ValueError naming ``what``: text, booleans and None are not numbers."""
    if value is None or isinstance(value, (str, bytes, bool)) or np.ndim(value) != 0:  # batches: batch_params
        raise ValueError(f"{what} = {value!r} is not a number")
    if not isinstance(value, numbers.Real):
        return value  # a 0-d array or a tracer (jit / grad): Params checks what it can
    if integral:
        if not (math.isfinite(value) and float(value).is_integer()):
            raise ValueError(f"{what} = {value!r} must be a whole number")
        return int(value)
    return float(value)


def get(name: str, **overrides):
    """Build a registered scene; ``overrides`` may name Params fields or the builder's options.

    Names and values are checked before anything is built: an unknown name lists the valid ones, a Params
    field or a numeric option given text says so (the Params ranges are checked by Params itself).
    """
    builder = _builder(name)
    opts = options(name)
    per_region = {key: _number(f"parameter {key}", v) for key, v in overrides.items() if "@" in key}
    overrides = {key: v for key, v in overrides.items() if "@" not in key}
    unknown = sorted(set(overrides) - set(field_names()) - set(opts))
    if unknown:
        raise ValueError(f"scene {name!r} has no parameter or option {unknown}; parameters (Params fields): "
                         f"{field_names()}; scene options: {sorted(opts)}")
    checked = {}
    for key, value in overrides.items():
        default = opts.get(key, inspect.Parameter.empty)
        if key in field_names():
            value = _number(f"parameter {key}", value)
        elif isinstance(default, numbers.Real) and not isinstance(default, bool):
            value = _number(f"scene option {key} (default {default!r})", value, integral=isinstance(default, int))
        checked[key] = value
    try:
        scene, params = builder(**checked)
    except TypeError as err:  # an option the layout sets itself: "got multiple values for keyword argument"
        if "multiple values" not in str(err):
            raise
        raise ValueError(f"scene {name!r} sets {str(err).split()[-1]} itself; it cannot be overridden") from None
    if per_region:  # "k@clay": a region's own value (checked against the scene's regions here)
        from ..regions import split_name

        missing = sorted({split_name(key)[1] for key in per_region} - set(scene.regions))
        if missing:
            raise ValueError(f"scene {name!r} has no region(s) {missing} (its regions: "
                             f"{list(scene.regions) or 'none'})")
        params = params.replace(**per_region)
    return scene, params


def names() -> list[str]:
    return sorted(SCENES)


def describe(name: str) -> str:
    """The first line of a scene builder's docstring: what the scene is."""
    return (inspect.getdoc(_builder(name)) or "").splitlines()[0]


__all__ = [
    "LAYOUTS",
    "SCENES",
    "MeshLayout",
    "column",
    "consolidation",
    "cut",
    "describe",
    "footing",
    "from_mesh",
    "get",
    "mesh_layout",
    "names",
    "options",
    "profile_metrics",
    "pulse",
    "strip_footing",
    "terzaghi",
    "terzaghi_reference",
    "vertical_cut",
    "wave_pulse",
]

"""Scene files (TOML): the oedometer example run from its file against Terzaghi, the examples validated,
and bad files refused before any compute with the file, table and key named."""

import re
from pathlib import Path

import jax
import numpy as np
import pytest

from otmjax import cli, scenefile
from otmjax.io import read_h5
from otmjax.params import Params

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_the_oedometer_file_settles_as_terzaghi_and_its_plate_carries_the_force(tmp_path, capsys):
    from test_plates import terzaghi_settlement

    jax.config.update("jax_enable_x64", True)
    out = tmp_path / "oedometer.h5"
    assert cli.main(["run", str(EXAMPLES / "oedometer.toml"), "--out", str(out), "--quiet"]) == 0
    back = read_h5(out)
    params = Params(E=30e6, nu=0.2, n0=0.3, k=1e-3, Kw=1e8, rho_s=2000.0, rho_w=1000.0, load=5000.0)  # the file's
    t, settlement = back.time, -back.plates["top"]["displacement"]
    s_inf = 5000.0 * 1.0 / float(params.constrained_modulus)  # m_v q H
    _, c_v = terzaghi_settlement(params, 1.0)
    pick = np.flatnonzero((c_v * t >= 0.05) & (c_v * t <= 1.0))[::40]  # T_v in [0.05, 1] (H = 1 m)
    ref = np.array([terzaghi_settlement(params, ti)[0] for ti in t[pick]])
    # the bars: 2 % of S∞ over T_v ∈ [0.05, 1] (measured 0.12 %); final (T_v = 2.5) within 1 % of
    # m_v q H (measured 0.9975); the reaction equals the applied force to 1 % once the waves have died
    # out (measured 6.8e-6 after 0.5 s)
    assert np.abs(settlement[pick] - ref).max() < 0.02 * s_inf
    assert settlement[-1] == pytest.approx(s_inf, rel=0.01)
    np.testing.assert_allclose(back.plates["top"]["force"][t > 0.5], 625.0, rtol=0.01)


@pytest.mark.parametrize("name", ["oedometer.toml", "two_layer_column.toml", "footing.toml"])
def test_the_examples_are_valid_scene_files(name, capsys):
    assert cli.main(["check", str(EXAMPLES / name)]) == 0
    assert f"{name}: ok" in capsys.readouterr().out


GOOD = """
material = "ehlers-eipper"
[geometry]
box = { width = 0.5, height = 1.0, spacing = 0.25 }
layers = [["clay", 0.5], ["sand", 0.5]]
[params]
k = 1e-4
[regions.clay]
k = 1e-5
[boundaries.top]
drained = true
plate = { force = 100.0, history = "ramp:0.1" }
[boundaries.base]
fixed = "xy"
[probes]
"mid" = [0.25, 0.5]
[run]
t_end = 0.1
"""


def _edit(text, old, new):
    assert old in text, old
    return text.replace(old, new)


BAD = [  # (edit of GOOD, the table and key the message must name, what it says)
    (("material = \"ehlers-eipper\"", "colour = 3\nmaterial = \"ehlers-eipper\""), r": colour: unknown key",
     "an unknown top-level key"),
    (("drained = true", "drained = true\nwet = true"), r"\[boundaries.top\] wet: unknown key", "an unknown key"),
    (("[regions.clay]", "[regions.silt]"), r"\[regions.silt\]: the geometry has no region 'silt'", "a missing region"),
    (("[boundaries.base]", "[boundaries.bottom]"), r"\[boundaries.bottom\]: names no facet", "a boundary naming no facet"),
    (("drained = true", "drained = true\nfixed = \"y\""), r"\[boundaries.top\] fixed: fixes y on nodes of the plate",
     "a plate and a fixed normal component"),
    (("plate = { force = 100.0, ", "plate = { "), r"\[boundaries.top.plate\] force: missing", "a plate without force"),
    (("spacing = 0.25", "spacing = 0.0"), r"\[geometry.box\] spacing: 0.0 must be > 0", "a non-positive spacing"),
    (("width = 0.5", "width = -0.5"), r"\[geometry.box\] width: -0.5 must be > 0", "a non-positive area"),
    (("history = \"ramp:0.1\"", "history = { csv = \"load.csv\" }"), (r"\[boundaries.top.plate\] history: .*load.csv.*"
     r"times must increase"), "a CSV history with decreasing times"),
    (("material = \"ehlers-eipper\"", "material = \"granite\""), r": material: unknown material 'granite'",
     "an unknown material"),
    (("k = 1e-4", "k = -1e-4"), r"\[params\] k: parameter k = -0.0001 is out of range", "a parameter out of range"),
    (("k = 1e-5", "k = 0.0"), r"\[regions.clay\] k: parameter k@clay = 0.0 is out of range", "a region's value out of range"),
    (("t_end = 0.1", "dt = 1e-4"), r"\[run\] t_end: missing", "no t_end"),
    (("history = \"ramp:0.1\"", "history = \"ramp\""), r"\[boundaries.top.plate\] history: 'ramp'", "a bad history"),
    (("\"mid\" = [0.25, 0.5]", "\"mid\" = [2.0, 0.5]"), r"\[probes\] mid: \[2.0, 0.5\] lies outside", "a probe outside"),
    (("fixed = \"xy\"", "fixed = \"xq\""), r"\[boundaries.base\] fixed: 'xq'", "a bad component"),
    (("[run]", "[run"), r"not valid TOML", "a TOML syntax error"),
    (("history = \"ramp:0.1\" }", "history = \"ramp:0.1\", tangential = \"fix\" }"),
     r"\[boundaries.top.plate\] tangential: 'fix' must be", "a bad tangential condition"),
    (("t_end = 0.1", "t_end = 0.1\nintegrator = \"euler\""), r"\[run\] integrator: unknown integrator 'euler'",
     "an unknown integrator"),
    (("t_end = 0.1", "t_end = 0.1\ndt = -1e-4"), r"\[run\] dt: -0.0001 must be > 0", "a negative dt"),
    (("layers = [[\"clay\", 0.5], [\"sand\", 0.5]]", "layers = 5"), r"\[geometry\] layers: must be", "layers not a list"),
    (("layers = [[\"clay\", 0.5], [\"sand\", 0.5]]", "layers = [[\"clay\", 0.4], [\"sand\", 0.6]]"),
     r"\[geometry\] box: layer interface at elevation 0.6 m is not on a grid line", "a layer off the grid"),
    (("plate = { force = 100.0, ", "plate = { force = 100.0, displacement = 0.01, "),
     r"\[boundaries.top.plate\] displacement: give either force .* not both", "a plate under force and displacement"),
    (("fixed = \"xy\"", "fixed = \"xy\"\ndisplacement = { y = -0.01 }"),
     r"\[boundaries.base\] displacement: y is both fixed and prescribed", "a fixed and prescribed component"),
    (("drained = true", "drained = true\ndisplacement = { x = 0.001 }"),
     r"\[boundaries.top\] plate: a plate and a prescribed displacement", "a rigid plate and a prescribed displacement"),
    (("fixed = \"xy\"", "pressure = { factor = 1.0, hist = \"step\" }"), r"\[boundaries.base.pressure\] hist: unknown key",
     "a pressure table's unknown key"),
    (("fixed = \"xy\"", "displacement = { history = \"ramp:1\" }"), r"\[boundaries.base\] displacement: .* give",
     "a displacement naming no component"),
    (("history = \"ramp:0.1\"", "history = \"harmonic\""), r"\[boundaries.top.plate\] history: 'harmonic'",
     "a harmonic history without its frequency"),
    (("drained = true", "drained = true\ntraction = { x = 1.0 }"),
     r"\[boundaries.top\] plate: a plate and a traction on one boundary", "a rigid plate and a traction"),
    (("fixed = \"xy\"", "traction = { z = 1.0 }"), r"\[boundaries.base\] traction: .* give", "a 2-D traction along z"),
    (("t_end = 0.1", "t_end = 0.1\nprobe_reading = \"nodes\""), r"\[run\] probe_reading: .*'nodes'.*\['field', 'points'\]",
     "an unknown probe reading"),
]


@pytest.mark.parametrize("edit, message, what", BAD, ids=[b[2] for b in BAD])
def test_a_bad_scene_file_is_refused_naming_the_file_table_and_key(tmp_path, capsys, edit, message, what):
    (tmp_path / "load.csv").write_text("t,factor\n0.0,0.0\n0.2,1.0\n0.1,1.0\n")
    path = tmp_path / "bad.toml"
    path.write_text(_edit(GOOD, *edit))
    with pytest.raises(scenefile.SceneFileError) as err:
        scenefile.load(path)
    assert str(err.value).startswith(f"{path}: ") and re.search(message, str(err.value)), str(err.value)
    assert cli.main(["check", str(path)]) == 2  # the CLI says the same, exit code 2
    assert re.search(message, capsys.readouterr().err)


def test_the_good_file_builds_its_regions_plate_and_probes(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    scene, params, run = scenefile.load(path)
    assert scene.regions == ("clay", "sand") and params.get("k@clay") == 1e-5 and params.get("k@sand") == 1e-4
    assert [p.name for p in scene.plates] == ["top"] and scene.plates[0].normal == "+y"
    assert scene.drained.sum() == 3 and scene.fixed[:, 1].sum() == 3 and run["t_end"] == 0.1
    labels = np.asarray(scene.point_region)
    # the clay is the top half: its points lie above 0.5 m, the sand's below
    assert scene.points[labels == 0, 1].min() > 0.5 > scene.points[labels == 1, 1].max()
    assert scene.probe_reading == "points"  # the default; [run] probe_reading chooses the field instead
    path.write_text(_edit(GOOD, "t_end = 0.1", "t_end = 0.1\nprobe_reading = \"field\""))
    assert scenefile.load(path)[0].probe_reading == "field"


@pytest.mark.slow  # 80 s: the gmsh mesh's 1,870 points over 5,500 steps, and the box
def test_the_footing_file_on_its_gmsh_mesh_reproduces_the_box_peak_pw(tmp_path):
    """Issue 16: examples/footing.toml (unstructured triangles from footing_gmsh.py, conditions by name)
    against the built-in box footing: peak pw at both probes and the largest pw at the points at the
    load's peak within 2 % (measured 0.31 %, 0.03 %, 0.95 %)."""
    from otmjax import scenes, simulate

    jax.config.update("jax_enable_x64", True)
    scene, params, run = scenefile.load(EXAMPLES / "footing.toml")
    box, box_params = scenes.get("strip-footing")
    assert params == box_params  # the file states the box's values
    run.pop("t_end")
    a, b = simulate(box, box_params), simulate(scene, params, **run)
    for probe in ("A", "B"):
        assert float(b.probes[probe]["pw"].max()) == pytest.approx(float(a.probes[probe]["pw"].max()), rel=0.02)
    peak = [next(s for s in r.snapshots if abs(s["t"] - 0.1) < 1e-3)["points_pw"].max() for r in (a, b)]
    assert peak[1] == pytest.approx(peak[0], rel=0.02)


def test_the_gmsh_example_meshes_the_footing_with_its_named_boundaries(tmp_path):
    pytest.importorskip("gmsh")
    import importlib.util

    from otmjax.scenes.mesh import mesh_layout

    spec = importlib.util.spec_from_file_location("footing_gmsh", EXAMPLES / "footing_gmsh.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    lay = mesh_layout(module.footing_mesh(tmp_path / "f.msh", spacing=1.0))
    assert set(lay.facets) == {"left", "right", "base", "top", "footing"} and set(lay.regions) == {"soil"}
    assert lay.volumes.sum() == pytest.approx(50.0, rel=1e-12)  # 5 m x 10 m
    # the footing's ∮ n dΓ is its 1 m of top, pointing up
    np.testing.assert_allclose(lay.integral("footing").sum(axis=0), [0.0, 1.0], atol=1e-12)

"""HDF5 restart files (every State leaf round-trips) and the XDMF index ParaView reads."""

import dataclasses
import json
from xml.etree import ElementTree as ET

import h5py
import jax
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.io import load_state, save_state, write_h5, write_xdmf
from otmjax.loads import Step
from otmjax.materials import DruckerPrager


@pytest.fixture(scope="module")
def run():
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t", load_history=Step())
    dt = 0.8 * otmjax.critical_time_step(scene, params)  # the base run of test_robust.py, compiled once
    res = otmjax.simulate(scene, params, t_end=80 * dt, dt=dt, chunk=40, snapshot_times=(0.0, 40 * dt))
    return scene, params, res


def test_state_round_trips_every_leaf(tmp_path, run):
    # with a Drucker-Prager history, itself a pytree (bᵉ, εᵖ), beside the int and bool leaves
    scene, params, res = run
    history = DruckerPrager().init_history(scene.n_points, np.float64)
    state = dataclasses.replace(res.final, history=dataclasses.replace(history, eps_p=history.eps_p + 0.01))
    path = tmp_path / "state.h5"
    save_state(path, state, scene_name=scene.name, params=params, info=res.info)
    back = load_state(path)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(state)
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(back), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with h5py.File(path) as f:
        assert f.attrs["scene"] == "t" and f.attrs["step"] == 80 and "history" in f["state"]
        assert json.loads(f.attrs["params"]) == params.as_dict()


def test_load_state_names_a_field_an_older_file_lacks(tmp_path, run):
    # a file from before a State field existed (by_node, session 5) must say so, not raise a bare KeyError
    scene, _, res = run
    path = tmp_path / "old.h5"
    save_state(path, res.final, scene_name=scene.name)
    with h5py.File(path, "a") as f:
        del f["state/by_node"]
    with pytest.raises(ValueError, match="no /state/by_node: it was written by an older otmjax"):
        load_state(path)


def test_load_state_refuses_other_files(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["time"] = np.zeros(3)
    with pytest.raises(ValueError, match="not an otmjax state file"):
        load_state(path)


def test_xdmf_references_every_dataset_with_its_shape(tmp_path, run):
    scene, params, res = run
    h5 = tmp_path / "run.h5"
    write_h5(h5, res, params=params, scene=scene)
    (tmp_path / "view").mkdir()
    paths = write_xdmf(h5, tmp_path / "view" / "run.xdmf")  # in another folder: a relative .h5 path
    assert paths == {"points": tmp_path / "view" / "run.xdmf", "nodes": tmp_path / "view" / "run.nodes.xdmf"}
    with h5py.File(h5) as f:
        for where, xdmf in paths.items():
            root = ET.parse(xdmf).getroot()
            assert root.tag == "Xdmf" and root.get("Version") == "3.0"
            (grids,) = root.find("Domain").findall("Grid")  # one collection per file: meshio reads one
            assert grids.get("Name") == where and grids.get("CollectionType") == "Temporal"
            steps = grids.findall("Grid")
            assert len(steps) == len(res.snapshots) == 3
            times = [float(g.find("Time").get("Value")) for g in steps]
            assert np.all(np.diff(times) > 0) and times[0] == 0.0
            for g in steps:
                assert g.get("Name") == f"{where} t={float(g.find('Time').get('Value')):.6g}"  # named blocks
                assert g.find("Topology").get("TopologyType") == "Polyvertex"
                assert g.find("Geometry").get("GeometryType") == "XY"
                names = {a.get("Name") for a in g.findall("Attribute")}
                assert names == ({"x", "pw", "sigma_eff", "sigma_total", "J", "eps_p"} if where == "points"
                                 else {"x", "u", "pw", "pw_coefficients"})
                for item in g.iter("DataItem"):
                    file, path = item.text.split(":")
                    assert (xdmf.parent / file).resolve() == h5.resolve()
                    shape = tuple(int(n) for n in item.get("Dimensions").split())
                    assert f[path].shape == shape
                    assert int(item.get("Precision")) == f[path].dtype.itemsize


def test_meshio_reads_the_xdmf_and_the_hdf5_file_is_left_as_it_was(tmp_path, run):
    """meshio failed on the landed main ("Only supports one grid right now": points and nodes were two
    collections in one file; its time-series reader takes the first collection and the wrong positions),
    and write_xdmf added datasets to the finished run file."""
    meshio = pytest.importorskip("meshio")
    scene, params, res = run
    h5 = tmp_path / "run.h5"
    write_h5(h5, res, params=params, scene=scene)
    before = h5.read_bytes()
    paths = write_xdmf(h5)
    assert h5.read_bytes() == before
    for where, xdmf in paths.items():
        with meshio.xdmf.TimeSeriesReader(xdmf) as reader:
            points, cells = reader.read_points_cells()
            assert cells[0].type == "vertex" and len(cells[0].data) == len(points)
            for k, snap in enumerate(res.snapshots):
                t, data, _ = reader.read_data(k)
                assert t == snap["t"]
                np.testing.assert_array_equal(data["pw"], snap[f"{where}_pw"])  # the same numbers, bit for bit
                np.testing.assert_array_equal(data["x"], snap[f"{where}_x"])
            np.testing.assert_array_equal(points, res.snapshots[0][f"{where}_x"])


# Files that are not what a reader expects: on the landed main each was a raw KeyError / OSError, or (XDMF)
# created empty files.


def test_readers_name_the_file_they_cannot_read(tmp_path, run):
    from otmjax.io import read_h5

    scene, params, res = run
    state = tmp_path / "state.h5"
    save_state(state, res.final, scene=scene, params=params, info=res.info)
    with pytest.raises(ValueError, match="is an otmjax state file .*load_state"):
        read_h5(state)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(state.read_bytes()[:2000])
    with pytest.raises(ValueError, match="truncated.h5' is not a readable HDF5 file"):
        load_state(truncated)
    with pytest.raises(ValueError, match="missing.h5' does not exist"):
        write_xdmf(tmp_path / "missing.h5")
    assert not list(tmp_path.glob("missing*"))


def test_writers_keep_an_existing_file_and_never_leave_half_a_file(tmp_path, run, monkeypatch):
    from otmjax import io

    scene, params, res = run
    path = tmp_path / "run.h5"
    path.write_text("precious")
    with pytest.raises(io.OutputPathError, match="run.h5' exists; it is kept"):
        write_h5(path, res, params=params, scene=scene)
    with pytest.raises(io.OutputPathError, match="exists; it is kept"):
        save_state(path, res.final, scene=scene)
    assert path.read_text() == "precious"

    def interrupted(*args):
        raise KeyboardInterrupt  # Ctrl-C while the file is being written

    monkeypatch.setattr(io, "_write_h5", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_h5(path, res, params=params, scene=scene, overwrite=True)
    assert path.read_text() == "precious" and sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


def test_a_checkpoint_refuses_another_scene_params_or_dtype_and_restores_dt(tmp_path, run):
    from otmjax.io import load_checkpoint

    scene, params, res = run
    path = tmp_path / "state.h5"
    save_state(path, res.final, scene=scene, params=params, info=res.info)
    ckpt = load_checkpoint(path)
    assert ckpt.dt == res.info["dt"] and ckpt.dtype == "float64" and ckpt.scene == scene.name
    ckpt.check(scene, params, np.float64)  # the same run: no complaint
    with pytest.raises(ValueError, match=r"k: 1e-05 in the file, 2e-05 now"):
        ckpt.check(scene, params.replace(k=2e-5), None)
    ckpt.check(scene, params.replace(k=2e-5), None, allow_changes=("k",))  # deliberate
    ckpt.check(scene, params.replace(k=2e-5), None, allow_changes="k")  # one name as a string, not its letters
    other = scenes.column(params, height=2.0, spacing=0.25, name="t", load_history=Step(), width=0.5)
    with pytest.raises(ValueError, match="scene: 't' .* in the file"):
        ckpt.check(other, params, None)
    with pytest.raises(ValueError, match="dtype: float64 in the file, float32 now"):
        ckpt.check(scene, params, np.float32)


def test_state_files_from_before_the_points_reading_keep_their_fingerprint(monkeypatch):
    # Files written before session 20 read their probes as the field, and their fingerprints left
    # probe_reading out: a scene reading the field must still hash without it (so they resume), and one
    # reading the points (today's default) must not match them (its records would switch reading mid-run)
    import dataclasses

    from otmjax import scene as scene_module
    from otmjax import scenes

    scene, _ = scenes.get("terzaghi", height=1.0, spacing=0.25)
    field = dataclasses.replace(scene, probe_reading="field")
    now = scene_module.fingerprint(field), scene_module.fingerprint(scene)
    plain = scene_module._at_default
    monkeypatch.setattr(scene_module, "_at_default",
                        lambda fld, value: fld.name == "probe_reading" or plain(fld, value))
    older = scene_module.fingerprint(field)  # as the files were hashed: no probe_reading at all
    assert now[0] == older and now[1] != older

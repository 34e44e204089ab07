"""The command line end to end on a tiny run: exit code, HDF5 and plot written."""

from otmjax import cli
from otmjax.io import read_h5


def test_run_writes_h5_and_plot(tmp_path, capsys):
    out, png = tmp_path / "r.h5", tmp_path / "r.png"
    code = cli.main(["run", "terzaghi", "--t-end", "0.02", "--out", str(out), "--plot", str(png), "--quiet"])
    assert code == 0
    back = read_h5(out)
    assert back.attrs["scene"] == "terzaghi" and back.attrs["stabilization"] == "adaptive"
    assert png.stat().st_size > 10_000  # a real figure, not an empty file
    assert "probe z=1" in capsys.readouterr().out


def test_unknown_scene_is_an_error_listing_the_valid_ones(capsys):
    assert cli.main(["run", "no-such-scene", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no-such-scene" in err and "consolidation" in err

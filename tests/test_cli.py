"""The command line end to end on a tiny run: exit code, HDF5 and plot written."""

import re

import pytest

from otmjax import cli
from otmjax.io import read_h5


def test_run_writes_h5_and_plot(tmp_path, capsys):
    out, png = tmp_path / "r.h5", tmp_path / "r.png"
    code = cli.main(["run", "terzaghi", "--t-end", "0.02", "--out", str(out), "--plot", str(png), "--quiet"])
    assert code == 0
    back = read_h5(out)
    # the default, auto, runs this elastic column on its inf-sup-stable layout unstabilized, and says why
    assert back.attrs["scene"] == "terzaghi" and back.attrs["stabilization"] == "none"
    assert back.attrs["stabilization_choice"].startswith("none: no plastic law")
    assert png.stat().st_size > 10_000  # a real figure, not an empty file
    assert "probe z=1" in capsys.readouterr().out


def test_a_tau0_the_run_would_not_use_is_refused(capsys):
    # auto runs the elastic column unstabilized: α = τ0 h/(ρ Vc) is not in its step, so --tau0 would change
    # nothing; on main it was silently ignored
    for given in (["--tau0", "0.3"], ["--set", "tau0=0.3"]):
        assert cli.main(["run", "terzaghi", "--t-end", "0.001", *given, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "--tau0 or --set" in err and "'none' adds no α" in err and "auto chose it" in err


def test_unknown_scene_is_an_error_listing_the_valid_ones(capsys):
    assert cli.main(["run", "no-such-scene", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no-such-scene" in err and "consolidation" in err


# Output paths are checked before the first step: on the landed main each of these computed the whole run
# and then died in h5py / PIL with a traceback, or overwrote the file silently.


def _refused_before_running(monkeypatch):
    def ran(*args, **kwargs):
        raise AssertionError("the CLI started the run before checking its outputs")

    monkeypatch.setattr(cli, "_record_every", ran)  # the CLI's last step before simulate


@pytest.mark.parametrize("flag", ["--out", "--plot", "--save-state"])
def test_an_output_in_a_missing_folder_is_refused_before_the_run(tmp_path, capsys, monkeypatch, flag):
    _refused_before_running(monkeypatch)
    bad = tmp_path / "nodir" / "x.h5"
    assert cli.main(["run", "terzaghi", "--t-end", "0.02", flag, str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "does not exist" in err and "Traceback" not in err


def test_an_existing_output_is_kept_unless_forced(tmp_path, capsys, monkeypatch):
    out = tmp_path / "notes.h5"
    out.write_text("my notes")
    with monkeypatch.context() as m:
        _refused_before_running(m)
        assert cli.main(["run", "terzaghi", "--t-end", "0.02", "--out", str(out), "--quiet"]) == 2
    assert out.read_text() == "my notes" and "exists; it is kept" in capsys.readouterr().err
    assert cli.main(["run", "terzaghi", "--t-end", "0.004", "--out", str(out), "--quiet", "--force"]) == 0
    assert read_h5(out).attrs["scene"] == "terzaghi"


def test_two_outputs_on_one_file_are_refused_before_the_run(tmp_path, capsys, monkeypatch):
    _refused_before_running(monkeypatch)
    same = str(tmp_path / "x.h5")
    assert cli.main(["run", "terzaghi", "--out", same, "--save-state", same, "--quiet"]) == 2
    assert "--save-state and --out name the same file" in capsys.readouterr().err


def test_scene_options_report_the_builders_own_defaults():
    from otmjax import scenes

    opts = scenes.options("consolidation")  # column's defaults, not Scene's (t_end 1.0, remap_every 1)
    assert opts["t_end"] == 7.5 and opts["remap_every"] == 20 and opts["capacity_slack"] == 1.1


def test_help_lists_every_scene_and_the_version(capsys):
    from otmjax import __version__, scenes

    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert __version__ in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = capsys.readouterr().out
    assert all(name in text for name in scenes.names()) and re.search(r"\(default:\s+0\.8\)", text)
    assert cli.main(["scenes"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len([ln for ln in lines if ln.split() and ln.split()[0] in scenes.names()]) == len(scenes.names())


@pytest.mark.parametrize("setting, words", [
    ("k=nan", "parameter k = nan is out of range"),
    ("k=abc", "parameter k = 'abc' is not a number"),
    ("nosuch=1", "has no parameter or option ['nosuch']; parameters"),
    ("height=abc", "scene option height (default 10.0) = 'abc' is not a number"),
    ("g=0", "parameter g = 0"),
])
def test_bad_settings_name_the_setting(capsys, setting, words):
    assert cli.main(["run", "terzaghi", "--set", setting, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


def test_an_infinite_t_end_is_refused(capsys):
    assert cli.main(["run", "terzaghi", "--t-end", "inf", "--quiet"]) == 2
    assert "t_end = inf must be > 0 s and finite" in capsys.readouterr().err


def test_calibrate_names_a_scene_mismatch_and_a_state_file(tmp_path, capsys):
    out, state = tmp_path / "t.h5", tmp_path / "s.h5"
    assert cli.main(["run", "terzaghi", "--t-end", "0.004", "--out", str(out), "--save-state", str(state),
                     "--quiet"]) == 0
    assert cli.main(["calibrate", "consolidation", "--data", str(out), "--steps", "1"]) == 2
    assert "recorded on scene 'terzaghi', not 'consolidation'" in capsys.readouterr().err
    assert cli.main(["calibrate", "terzaghi", "--data", str(state), "--steps", "1"]) == 2
    assert "is an otmjax state file" in capsys.readouterr().err


@pytest.mark.slow  # ~45 s on 2 cores (the reverse-mode compile); the CSV reader's errors are tested below
def test_calibrate_reads_a_csv_of_pw_and_settlement_series_and_fits_a_layers_k(tmp_path, capsys):
    """The CSV path end to end: data written from a run with k@clay = 1e-4, the fit from 2x off moves k@clay
    towards it (a few steps: this checks the plumbing; tests/test_regions.py checks the recovery)."""
    import json

    import jax

    import otmjax
    from otmjax import scenes

    jax.config.update("jax_enable_x64", True)
    opts = ["--set", "height=1.0", "--set", "width=0.5", "--set", "spacing=0.25", "--set",
            "layers=(('clay', 0.5), ('sand', 0.5))", "--set", "probe_depths=(0.25, 0.5)"]
    scene, params = scenes.get("terzaghi", height=1.0, width=0.5, spacing=0.25, layers=(("clay", 0.5), ("sand", 0.5)),
                               probe_depths=(0.25, 0.5))
    res = otmjax.simulate(scene, params.replace(**{"k@clay": 1e-4}), t_end=0.05)
    rows = ["t,z=0.5,z=0.25:settlement"] + [f"{float(t):.17g},{float(p):.17g},{-float(u):.17g}" for t, p, u in
                                            zip(res.times[4::5], res.probes["z=0.5"]["pw"][4::5],
                                                res.probes["z=0.25"]["u"][4::5, 1])]
    csv = tmp_path / "measured.csv"
    csv.write_text("\n".join(rows) + "\n")
    out = tmp_path / "fit.json"
    code = cli.main(["calibrate", "terzaghi", *opts, "--data", str(csv), "--fit", "k@clay", "--start", "k@clay=2e-4",
                     "--steps", "2", "--weight", "z=0.25:settlement=0.5", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    summary = json.loads(out.read_text())
    assert summary["start"]["k@clay"] == 2e-4
    assert 1e-4 < summary["fitted"]["k@clay"] < 2e-4  # moved towards the truth
    assert "fitted k@clay to 2 series" in capsys.readouterr().out


@pytest.mark.parametrize("text, message", [
    ("z=1\n0.1,5\n", "the first row must be a header"),
    ("t,z=1\n0.1,5\n0.05,6\n", "row 3: time 0.05 does not increase"),
    ("t,z=1\n0.1,abc\n", "row 2, column z=1: 'abc' is not a number"),
    ("t,z=1,z=2\n0.1,5\n", r"column\(s\) \['z=2'\] hold no value"),
])
def test_a_bad_data_csv_is_refused_naming_the_row_and_column(tmp_path, capsys, text, message):
    csv = tmp_path / "bad.csv"
    csv.write_text(text)
    assert cli.main(["calibrate", "terzaghi", "--data", str(csv), "--fit", "k", "--steps", "1"]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "bad.csv" in err

"""Run control between chunks: Ctrl-C keeps what was computed, a human ETA, long-run warnings, the record
cadence. Each of these failed on the landed main (a traceback and no result, raw seconds, silence)."""

import signal
import sys
import warnings

import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.loads import Step
from otmjax.runcontrol import Interrupts, LongRunWarning, format_duration

simulate_module = sys.modules["otmjax.simulate"]
adjoint_module = sys.modules["otmjax.adjoint"]


def small():
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t", load_history=Step())
    return scene, params, 0.8 * otmjax.critical_time_step(scene, params)


@pytest.fixture
def ctrl_c_during_setup(monkeypatch):
    """Ctrl-C while simulate sets up (as a user does during the first compilation): it must not raise."""
    rest = simulate_module._rest_state

    def rest_then_signal(*args):
        out = rest(*args)
        signal.raise_signal(signal.SIGINT)
        return out

    monkeypatch.setattr(simulate_module, "_rest_state", rest_then_signal)


def test_ctrl_c_stops_at_the_chunk_boundary_and_keeps_the_records(ctrl_c_during_setup, capsys):
    scene, params, dt = small()
    before = signal.getsignal(signal.SIGINT)
    res = otmjax.simulate(scene, params, t_end=200 * dt, dt=dt, chunk=40)
    info = res.info
    # the first chunk (40 steps) ran, nothing after it; the records and the state end there
    assert info["interrupted"] == {"step": 40, "t": float(res.final.t), "signal": "SIGINT"}
    assert info["steps_run"] == 40 and len(res.times) == 40 and int(res.final.step) == 40
    assert "interrupted by SIGINT at step 40" in info["report"] and info["diverged_at"] is None
    assert res.snapshots[-1]["t"] == float(res.final.t)
    assert "stopping at the end of this chunk" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is before  # restored after the run


def test_a_second_ctrl_c_aborts():
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt), Interrupts() as stop:
        signal.raise_signal(signal.SIGINT)
        assert stop.signal == "SIGINT"
        signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


def test_the_cli_writes_an_interrupted_run_and_exits_130(tmp_path, ctrl_c_during_setup):
    from otmjax import cli
    from otmjax.io import read_h5

    out = tmp_path / "i.h5"
    assert cli.main(["run", "terzaghi", "--t-end", "1.0", "--out", str(out), "--quiet"]) == 130  # 2 chunks
    back = read_h5(out)
    assert back.attrs["interrupted"]["step"] == back.attrs["steps_run"] < back.attrs["n_steps"]
    assert back.time[-1] == pytest.approx(back.attrs["interrupted"]["t"], rel=1e-12)


@pytest.mark.parametrize("seconds, text", [(0.42, "0.4 s"), (42.4, "42 s"), (312, "5 min 12 s"),
                                           (3 * 3600 + 5 * 60, "3 h 05 min"), (20452039, "236 d 17 h")])
def test_eta_reads_as_a_duration(seconds, text):
    assert format_duration(seconds) == text


def test_a_long_run_is_announced_before_its_first_step(monkeypatch):
    # Kw = 1e12 takes dt down ~7x; nothing was said on the landed main
    def ran(*args, **kwargs):
        raise AssertionError("a step ran before the warning")

    scene, params, _ = small()
    monkeypatch.setattr(adjoint_module, "_advance", ran)
    with pytest.raises(AssertionError, match="a step ran"), pytest.warns(LongRunWarning) as caught:
        otmjax.simulate(scene, params.replace(Kw=1e12), t_end=1.0, warn_steps=10**4)
    message = str(caught[0].message)
    assert "steps of dt = " in message and "warn_steps = 10,000" in message and "MB" in message
    with warnings.catch_warnings():
        warnings.simplefilter("error", LongRunWarning)
        with pytest.raises(AssertionError, match="a step ran"):
            otmjax.simulate(scene, params.replace(Kw=1e12), t_end=1.0, warn_steps=None)


def test_record_every_thins_the_records_and_ends_on_the_last_step():
    scene, params, dt = small()
    full = otmjax.simulate(scene, params, t_end=83 * dt, dt=dt, chunk=40)
    thin = otmjax.simulate(scene, params, t_end=83 * dt, dt=dt, chunk=40, record_every=10)
    keep = np.r_[np.arange(9, 83, 10), 82]  # steps 10, 20, ..., 80 and the last, 83
    np.testing.assert_array_equal(np.asarray(thin.times), np.asarray(full.times)[keep])
    np.testing.assert_array_equal(np.asarray(thin.probes["z=1"]["pw"]), np.asarray(full.probes["z=1"]["pw"])[keep])
    with pytest.raises(ValueError, match="record_every = 0 must be a whole number"):
        otmjax.simulate(scene, params, t_end=83 * dt, record_every=0)


def test_an_unknown_adjoint_is_named():
    scene, params, dt = small()
    with pytest.raises(ValueError, match="adjoint = 'foo' is not an adjoint; valid names are"):
        otmjax.simulate(scene, params, t_end=10 * dt, adjoint="foo")


def test_a_long_run_predicts_its_wall_time_from_the_first_chunk():
    # the "predicted wall time from the first chunk": on the landed main only the step count was said
    scene, params, dt = small()
    with pytest.warns(LongRunWarning) as caught:
        otmjax.simulate(scene, params, t_end=300 * dt, dt=dt, chunk=100, warn_steps=200)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 2 and "300 steps" in messages[0]
    assert "predicted wall time from the first chunk (100 steps in" in messages[1]
    assert "for the 300 steps" in messages[1]

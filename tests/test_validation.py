"""Bad input fails before the first step, with a message naming the parameter, its value and valid range."""

import dataclasses
import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import cli, scenes
from otmjax.materials import DruckerPrager
from otmjax.neighbors import NeighborCapacityError
from otmjax.stabilization import PROJECTION
from otmjax.step import build_model, initial_state

adjoint_module = sys.modules["otmjax.adjoint"]


def column(**kw):
    params = kw.pop("params", otmjax.Params())
    return scenes.column(params, height=2.0, spacing=0.25, name="t", **kw), params


@pytest.fixture
def no_steps(monkeypatch):
    """Fail the test if simulate gets as far as running a chunk of steps."""

    def stepped(*args, **kwargs):
        raise AssertionError("simulate ran a step before rejecting its input")

    # every runner the adjoint policies have: the host's while loop (_advance) and the scans under jit / grad
    for runner in ("_advance", "_jit_chunk", "_jit_checkpointed_blocks"):
        monkeypatch.setattr(adjoint_module, runner, stepped)


@pytest.mark.parametrize(
    "name, value, valid",
    [
        ("k", 0.0, "(0.0, inf)"),
        ("k", -1e-5, "(0.0, inf)"),
        ("E", -4e6, "(0.0, inf)"),
        ("rho_s", 0.0, "(0.0, inf)"),
        ("rho_w", -1000.0, "(0.0, inf)"),
        ("Kw", 0.0, "(0.0, inf)"),
        ("nu", 0.5, "(-1.0, 0.5)"),
        ("nu", -1.0, "(-1.0, 0.5)"),
        ("n0", 0.0, "(0.0, 1.0)"),
        ("n0", 1.0, "(0.0, 1.0)"),
        ("gamma_lme", 0.0, "(0.0, inf)"),
    ],
)
def test_out_of_range_parameter_is_refused(name, value, valid):
    with pytest.raises(ValueError) as err:
        otmjax.Params(**{name: value})
    assert f"parameter {name} = {value!r}" in str(err.value) and valid in str(err.value)


@pytest.mark.parametrize("rho_s", [1000.0, 900.0])
def test_grains_no_denser_than_water_are_refused(rho_s):
    # ρs ≤ ρw makes the pressure equation anti-diffusive (params.validate); the message names both densities
    with pytest.raises(ValueError, match=f"parameter rho_s = {rho_s!r} must exceed rho_w = 1000.0"):
        otmjax.Params(rho_s=rho_s)
    otmjax.Params(rho_s=1000.5)  # just above: accepted


@pytest.mark.parametrize("name, value", [("k", 0.0), ("nu", 0.5), ("Kw", -1.0), ("n0", 1.2)])
def test_simulate_checks_parameters_that_skipped_the_constructor(name, value, no_steps):
    # eqx.tree_at builds a Params without running __check_init__: simulate checks again itself
    scene, params = column()
    bad = eqx.tree_at(lambda p: getattr(p, name), params, jnp.asarray(value))
    with pytest.raises(ValueError, match=f"parameter {name} = {value!r} is out of range"):
        otmjax.simulate(scene, bad, t_end=1e-3)


def test_material_law_validates_its_own_parameters(no_steps):
    # Drucker-Prager softening below its bound is valid for Params (H is any real) but not for the law
    scene, params = column(material=DruckerPrager())
    params = params.replace(cohesion=1e3, hardening=-1e12)
    with pytest.raises(ValueError, match="parameter 'hardening' = .* valid range"):
        otmjax.simulate(scene, params, t_end=1e-3)


def test_neighbour_capacity_too_small_names_the_capacity_needed(no_steps):
    scene, params = column(capacity=4)
    with pytest.raises(NeighborCapacityError, match=r"capacity = 4\).*pass capacity>=\d+"):
        otmjax.simulate(scene, params, t_end=1e-3)


def test_dt_above_cfl_bound(no_steps):
    scene, params = column()
    bound = otmjax.critical_time_step(scene, params)
    with pytest.raises(ValueError, match=rf"dt = .* exceeds the CFL bound h/Vc = {bound:.4g} s"):
        otmjax.simulate(scene, params, t_end=1e-3, dt=2 * bound)


@pytest.mark.parametrize("t_end", [0.0, -1.0])
def test_t_end_must_be_positive(t_end, no_steps):
    scene, params = column()
    with pytest.raises(ValueError, match=r"t_end = .* must be > 0 s"):
        otmjax.simulate(scene, params, t_end=t_end)


def test_unsupported_dtype(no_steps):
    scene, params = column()
    with pytest.raises(ValueError, match="dtype = float16 .* valid dtypes are float32 and float64"):
        otmjax.simulate(scene, params, t_end=1e-3, dtype="float16")


def test_probe_outside_the_domain():
    scene, _ = column()
    domain = r"\[\[0.0, 0.0\], \[1.0, 2.0\]\]"
    with pytest.raises(ValueError, match=rf"probe 'far' at .*5\.0.* lies outside the domain {domain}"):
        dataclasses.replace(scene, probes=(("far", (5.0, 0.5)),))


def test_a_probe_without_a_position_is_refused_by_name_and_numpy_depths_are_plain_floats():
    import warnings

    scene, _ = column()
    for bad in (1.0, "xy", (0.5, 0.5, 0.5)):
        with pytest.raises(ValueError, match=r"probe 'p' at .*: a position is 2 coordinates"):
            dataclasses.replace(scene, probes=(("p", bad),))
    with warnings.catch_warnings():  # numpy scalars made equinox warn of a JAX array set static
        warnings.simplefilter("error")
        moved = dataclasses.replace(scene, probes=(("p", (np.float64(0.5), np.float32(1.0))),))
    assert moved.probes == (("p", (0.5, 1.0)),) and all(type(c) is float for c in moved.probes[0][1])


def test_unknown_scene_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown scene 'colum'; valid names are \['consolidation', "):
        scenes.get("colum")


def test_unknown_parameter_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['kk'\]; valid names are \['E', 'nu', "):
        otmjax.Params().replace(kk=1.0)


def test_resume_state_that_does_not_fit(no_steps):
    scene, params = column()
    state = initial_state(build_model(scene, params, PROJECTION), params)
    bad = dataclasses.replace(state, x=state.x[:40])
    with pytest.raises(ValueError, match=r"initial_state\.x is float64\[40, 2\]; this scene needs .*\[45, 2"):
        otmjax.simulate(scene, params, t_end=1e-3, initial_state=bad)
    with pytest.raises(ValueError, match=r"t_end = 0.0001 s must be after the initial state's t = 0.001 s"):
        otmjax.simulate(scene, params, t_end=1e-4, initial_state=dataclasses.replace(state, t=state.t + 1e-3))


def test_cli_reports_unknown_names(capsys):
    assert cli.main(["run", "consolidation", "--set", "kk=1", "--quiet"]) == 2
    assert "kk" in capsys.readouterr().err
    assert cli.main(["run", "consolidation", "--set", "nu=0.7", "--quiet"]) == 2
    assert "parameter nu = 0.7" in capsys.readouterr().err

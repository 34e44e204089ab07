"""Spectral radius of the linearized step (REFERENCE.md E.4 items 1, 2, 4), on a small undrained column."""

import math

import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.stability import spectral_radius

# k = 1e-12 m/s: the undrained limit, where Darcy flow damps nothing (E.4 item 1).
PARAMS = otmjax.Params(k=1e-12, tau0=0.25)
SCENE = scenes.column(PARAMS, height=1.5, width=0.5, spacing=0.25, name="stability", probe_depths=())
STABLE = 1 + 1e-9  # round-off of the eigenvalue computation on a ~300-dimensional matrix


def rho(integrator, stabilization, cfl):
    return spectral_radius(SCENE, PARAMS, integrator=integrator, stabilization=stabilization, cfl=cfl)


# slow: ~60 s each on 2 cores (a dense Jacobian's eigenvalues); auto's choices (none, and local at τ0 = 1 in
# test_stabilization) stay in the default suite, and test_column checks the paper scheme's failure by simulation
@pytest.mark.slow
@pytest.mark.parametrize("cfl", [0.2, 0.8])
def test_paper_predictor_corrector_unstabilized_grows(cfl):
    # E.4 item 1: one undamped pressure mode grows by sqrt(1 + (ω dt)²) with ω dt ≤ CFL for the highest
    # mode, so 1 < ρ ≤ sqrt(1 + CFL²); measured 1.0149 at 0.2 and 1.216 at 0.8 (E.4's 1-D: 1.0198 / 1.28).
    r = rho("predictor-corrector", "none", cfl)
    assert 1.005 < r <= math.sqrt(1 + cfl**2) + 1e-9


@pytest.mark.slow  # ~45 s
def test_dme_as_printed_is_worse_than_none():
    # E.4 item 2: -α on both terms is "wide minus compact", anti-diffusive (E.4: 1.65 at CFL 0.8)
    assert rho("predictor-corrector", "dme", 0.8) > rho("predictor-corrector", "none", 0.8) + 0.1


@pytest.mark.slow  # ~85 s on 2 cores: a dense Jacobian; a non-default strategy
def test_stable_pairing_is_stable_inside_its_window():
    # E.4 item 2: at CFL 0.2 the stable pairing is stable for τ0 in 0.1-1 (here 0.25)
    assert rho("predictor-corrector", "stable-pairing", 0.2) <= STABLE


@pytest.mark.parametrize("stabilization", [pytest.param(s, marks=pytest.mark.slow)
                                           for s in ("projection", "adaptive")]
                         + ["auto", "auto-drained"])  # the default's claims stay in the default suite
def test_leapfrog_is_stable_at_cfl_0_8(stabilization):
    # E.4 item 4: the staggered ordering is stable without stabilization (auto on this elastic column: none),
    # and ours keep it stable (the adaptive one is linearized fully on, W = 1: its weight only scales that
    # operator down; the plastic strategy is test_stabilization's local one). auto's check on a
    # 1 m column (15 nodes against 21: a third of the eigenvalue work), undrained at 0.8 h/Vc and drained
    # (k = 1e-3 m/s) at the dt simulate chooses: 0.8 x the pore-pressure diffusion bound, which governs
    # there (at 0.8 h/Vc rho = 9.7)
    if stabilization.startswith("auto"):
        from otmjax.stability import simulate_time_step

        for k in (1e-12,) if stabilization == "auto" else (1e-3,):
            p = PARAMS.replace(k=k)
            small = scenes.column(p, height=1.0, width=0.5, spacing=0.25, name="stability", probe_depths=())
            dt = None if k < 1e-9 else simulate_time_step(small, p)
            r = spectral_radius(small, p, integrator="leapfrog", stabilization="auto", cfl=0.8, dt=dt)
            assert r <= 1 + 1e-12, k  # issue 18's bound; measured 1 + 2.4e-15 and 1 + 2.7e-15
        return
    assert rho("leapfrog", stabilization, 0.8) <= STABLE


@pytest.mark.slow  # ~50 s on 2 cores: a dense Jacobian and its eigenvectors
def test_modes_are_the_columns_undrained_quarter_waves():
    # The undrained column (k → 0) fixed at the base, free and drained on top: continuum modes at
    # f_n = (2n - 1) Vc / (4H) (Eq. 14's Vc), pw ∝ the strain cos(π y / 2H) for n = 1. The leapfrog's discrete
    # frequencies differ by LME's dispersion, O((kh)²): measured 0.15 % (n = 1) and 1.4 % (n = 2) at 80 and 27
    # nodes per wavelength; 3 % bounds both. Undrained and unstabilized nothing damps: |λ| = 1 (undamped).
    from otmjax.analytic import p_wave_speed
    from otmjax.stability import modes

    p = otmjax.Params(k=1e-12)
    height = 5.0
    scene = scenes.column(p, height=height, width=0.25, spacing=0.25, name="modes", probe_depths=())
    found = modes(scene, p, count=2000, cfl=0.5)
    assert not [m for m in found if m.kind == "growing"]
    # the soil's modes that compress the water (the others: shear of the two node columns, pw-free)
    wet = sorted((m for m in found if m.pw_share > 1e-4 and m.kind == "undamped"), key=lambda m: m.frequency)
    vc = float(p_wave_speed(p.E, p.nu, p.n0, p.rho_s, p.rho_w, p.Kw))
    for n, mode in zip((1, 2), wet):
        assert mode.frequency == pytest.approx((2 * n - 1) * vc / (4 * height), rel=0.03)
    first = wet[0]
    y = np.asarray(scene.points)[:, 1]
    shape = np.cos(np.pi * y / (2 * height))
    assert abs(np.corrcoef(first.pw_points, shape)[0, 1]) > 0.99

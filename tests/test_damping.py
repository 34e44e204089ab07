"""Damping policies (``otmjax.damping``) against analytic references."""

import dataclasses
import math

import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.analytic import constrained_modulus
from otmjax.damping import Local, Rayleigh
from otmjax.loads import Ramp
from otmjax.stability import modes


def _dry_column(height=4.0, spacing=0.5, **kw):
    """The D.1 column with every node drained (pw = 0): the skeleton alone, under the load in 10 ms."""
    scene, params = scenes.get("terzaghi", height=height, spacing=spacing, load_history=Ramp(0.01),
                               probe_depths=(), **kw)
    return dataclasses.replace(scene, drained=np.ones(scene.n_nodes, bool)), params


def test_ratio_is_met_at_both_frequencies():
    # ξ(ω) = α_M / (2ω) + β_K ω / 2 (the damping ratio of a mode of angular frequency ω under C = α M + β K)
    d = Rayleigh.from_ratio(0.05, 2.0, 50.0)
    for f in (2.0, 50.0):
        w = 2 * math.pi * f
        assert d.mass / (2 * w) + d.stiffness * w / 2 == pytest.approx(0.05, rel=1e-12)


@pytest.mark.slow  # ~40 s: compiling the linearized step's Jacobian
def test_mass_damping_decays_every_mode_at_its_analytic_rate():
    # the leapfrog with v_{k+1/2} = ((1 - c) v_{k-1/2} + dt ü)/(1 + c), c = α_M dt / 2: for every oscillatory
    # mode of M ü = -K u, λ² (1 + c) - λ (2 - ω² dt²) + (1 - c) = 0, so |λ|² = (1 - c)/(1 + c) whatever ω.
    # The OTM step also transports the points (x_p, F), which the linearization couples in at O(dt²):
    # measured |λ| up to 6.4e-8 above the formula (the undamped |λ| = 1 is 1.3e-2 away); 1e-6 bounds it.
    scene, params = _dry_column(height=2.0)
    alpha, cfl = 50.0, 0.5
    dt = cfl * otmjax.critical_time_step(scene, params)
    c = 0.5 * alpha * dt
    found = modes(scene, params, integrator=otmjax.Leapfrog(damping=Rayleigh(mass=alpha)), cfl=cfl, count=500)
    moving = [m for m in found if abs(m.eigenvalue.imag) > 1e-6 and np.abs(m.u).max() > 0]  # oscillatory
    assert len(moving) > 5
    for m in moving:
        assert m.modulus == pytest.approx(math.sqrt((1 - c) / (1 + c)), abs=1e-6)


@pytest.mark.parametrize("damping", [Local(0.8), Rayleigh(mass=2 * 2 * math.pi * 3.5)])
def test_damping_brings_a_step_load_to_its_static_settlement(damping):
    # the skeleton alone under a step load q: the static settlement is q H / D (D the oedometric modulus);
    # undamped the leapfrog rings about it forever (no dissipation at all: pw = 0), damped it settles.
    # Measured on this column: local 0.8 within 1 % from 0.94 s, mass (ξ = 1 at f1 = Vp/4H) from 0.30 s;
    # 1.5 s leaves room. 1 %: the LME discretization's static error here is 0.1 %.
    scene, params = _dry_column(t_end=1.5)
    static = float(params.load) * 4.0 / float(constrained_modulus(float(params.E), float(params.nu)))

    def settlement(model, p, s):
        return -s.u[:, 1].min()

    save = otmjax.SaveAt(every=20, fn=settlement)
    runs = {}
    for name, d in (("none", None), ("damped", damping)):
        res = otmjax.simulate(scene, params, integrator=otmjax.Leapfrog(damping=d), stabilization="none", saveat=save)
        runs[name] = np.asarray(res.saved) / static
    assert abs(runs["damped"][-1] - 1) < 0.01
    assert np.abs(runs["none"][-len(runs["none"]) // 4:] - 1).max() > 0.2  # the undamped one still rings


def test_bad_damping_is_refused_with_the_bound():
    with pytest.raises(ValueError, match="must be a finite number ≥ 0"):
        Rayleigh(mass=-1.0)
    with pytest.raises(ValueError, match=r"must be in \[0, 1\)"):
        Local(1.0)
    scene, params = _dry_column()
    params = params.replace(Kw=1e-3)  # nearly no water stiffness: Vc is the skeleton's
    dt_crit = otmjax.critical_time_step(scene, params)
    with pytest.raises(ValueError, match="stiffness damping"):
        # the dry column (pw = 0 everywhere) is all skeleton: β_K = dt_crit gives ξ = 1 at ω_max = 2/dt_crit,
        # so dt ≤ 0.41 dt_crit, and the default dt is 0.8 dt_crit
        otmjax.simulate(scene, params, t_end=0.01,
                        integrator=otmjax.Leapfrog(damping=Rayleigh(stiffness=dt_crit)))

"""Gradients of a plastic run (Drucker–Prager vertical cut) with respect to cohesion and friction angle."""

import jax
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.stabilization import get
from otmjax.step import build_model, reaction_force

# A coarse cut (4 × 4 cells), the strip pushed 0.1 m in 1 s at dt = 1 ms: 1,000 steps, LME re-mapped every
# step, with material points on the yield cone (checked) so the cone return is on the differentiated path.
SCENE, PARAMS = scenes.get("vertical-cut", cells=4, strip=2.5, points_per_cell=1, snapshot_times=())
MODEL = build_model(SCENE, PARAMS, get("projection"))
T_END = 1.0


def reaction(c, phi):
    p = PARAMS.replace(cohesion=c, phi=phi)
    res = otmjax.simulate(SCENE, p, t_end=T_END, dt=1e-3)  # the paper's step, below this coarse CFL bound
    return reaction_force(MODEL, p, res.final)[1], res


@pytest.mark.slow  # ~40 s on 2 cores
def test_reaction_gradient_wrt_cohesion_and_friction_matches_central_differences():
    c0, phi0 = float(PARAMS.cohesion), float(PARAMS.phi)
    _, res = reaction(c0, phi0)
    assert res.info["n_steps"] >= 1000
    assert int((np.asarray(res.final.eps_p) > 0).sum()) >= 2  # plastic: the return map is exercised
    grad_c, grad_phi = jax.grad(lambda c, f: reaction(c, f)[0], argnums=(0, 1))(c0, phi0)
    # Central differences with a relative step of 1e-5. The response is smooth only piecewise: the slope
    # kinks where a point's path changes (yield onset a step earlier, a Newton iteration more). Measured in
    # φ: a 0.05 % slope drop at +5e-5 φ0, which a 1e-4 step straddles (FD off by 1.4e-4) and a 1e-5 step
    # does not (6e-8). Truncation at 1e-5 is ~1e-10 relative, rounding ~1e-16·|R|/h ~ 3e-6; the issue's
    # 1e-4 bar leaves room for both.
    for x0, g, which in ((c0, grad_c, 0), (phi0, grad_phi, 1)):
        h = 1e-5 * x0
        args_p, args_m = [c0, phi0], [c0, phi0]
        args_p[which] += h
        args_m[which] -= h
        fd = (float(reaction(*args_p)[0]) - float(reaction(*args_m)[0])) / (2 * h)
        assert abs(float(g) - fd) <= 1e-4 * abs(fd), (which, float(g), fd)

"""The stencil's operators and the kernels under them against straightforward versions written here
(float64, round-off agreement).

The stencil's two implementations (scatter-add; read by node) must give the same sums; closed-form 2×2
Newton solves with early exit in the LME, one-scatter assemblies, contractions over the neighbour slots as
one variadic reduce and the one-compilation (while-loop) chunk runner the results of the plain formulas;
the lagged consistency sweep those of sweep-then-apply, to the sweep's own residual.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import kernels, kinematics, scenes
from otmjax.adjoint import _run_chunk
from otmjax.integrators import get as get_integrator
from otmjax.kinematics import shape_functions
from otmjax.layouts import axis, rectangle
from otmjax.lme import cutoff_radius, lme_shape_functions
from otmjax.stabilization import get as get_stabilization
from otmjax.stencil import NodeStencil, Stencil, consistent_gradients
from otmjax.step import build_model, initial_state
from otmjax.timestep import critical_time_step


def _lme_reference(x, nodes, beta):
    """Plain LME: Newton on log Z over *all* nodes with numpy's general solve, N and ∇N by the formula
    ∇N_a = -N_a J⁻¹ (x - x_a) (Arroyo & Ortiz 2006, Eq. 25)."""
    lam = np.zeros(2)
    d = x - nodes  # (n, 2)
    for _ in range(100):
        f = -beta * (d**2).sum(1) + d @ lam
        w = np.exp(f - f.max())
        N = w / w.sum()
        r = N @ d
        J = (N[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) - np.outer(r, r)
        lam -= np.linalg.solve(J, r)
        if np.linalg.norm(r) < 1e-14:
            break
    dN = -N[:, None] * (np.linalg.solve(J, d.T).T)
    return N, dN


def test_lme_matches_a_plain_dense_newton():
    # Reference: the same neighbour set, numpy's general solve, Newton to |r| < 1e-14 m. The fast path
    # (closed-form 2×2 solves, trust region, early exit at |r| < 1e-10 m, one last Newton step) must agree to
    # ~1e-12: the final step squares the 1e-10 residual.
    a = axis(1.0, length=6.0)
    nodes = np.asarray(rectangle(a, a).nodes)
    rng = np.random.default_rng(3)
    x = rng.uniform(2.0, 4.0, (20, 2))
    gamma = 1.8
    radius = float(cutoff_radius(1.0, gamma))
    K = 40
    dist = np.linalg.norm(x[:, None] - nodes[None], axis=-1)
    order = np.argsort(dist, axis=1)[:, :K]
    mask = np.take_along_axis(dist, order, 1) <= radius
    shape = lme_shape_functions(jnp.asarray(x), jnp.asarray(nodes), jnp.asarray(np.where(mask, order, 0)),
                                jnp.asarray(mask), jnp.asarray(gamma))
    for p in range(len(x)):
        near = order[p][mask[p]]
        N_ref, dN_ref = _lme_reference(x[p], nodes[near], gamma)
        assert np.abs(np.asarray(shape.N[p])[mask[p]] - N_ref).max() < 1e-12
        assert np.abs(np.asarray(shape.dN[p])[mask[p]] - dN_ref).max() < 1e-12


def test_one_scatter_assembly_matches_a_loop():
    rng = np.random.default_rng(0)
    P, K, n = 30, 7, 25
    nbr = rng.integers(0, n, (P, K))
    vals = rng.standard_normal((P, K, 3))
    ref = np.zeros((n, 3))
    for p in range(P):
        for k in range(K):
            ref[nbr[p, k]] += vals[p, k]
    out = np.asarray(kernels.scatter(jnp.asarray(vals), jnp.asarray(nbr), n))
    assert np.abs(out - ref).max() < 1e-13


@pytest.mark.slow  # ~45 s; every simulate test runs the one-compilation runner
def test_one_compilation_chunk_runner_matches_the_scan():
    # simulate (not traced) runs chunks as a while loop of traced length; reverse mode uses lax.scan. Same
    # formulas, compiled apart: rounding differs, and the LME Newton's early exit (|r| < 1e-10 m) turns a
    # rounding difference into a different iteration count now and then, i.e. N moves by ~1e-10. The
    # leapfrog carries such differences without growth: measured 1.5e-9 (none) and 1.7e-9 (adaptive) of
    # max|pw| after 271 steps, whatever the chunk length; 1e-8 leaves room, 1e-6 would be a real change.
    scene, params = scenes.get("consolidation", height=4.0, spacing=((3.0, 0.5), (1.0, 0.25)))
    res = otmjax.simulate(scene, params, t_end=0.01, chunk=37, snapshot_times=())
    model = build_model(scene, params, get_stabilization(res.info["stabilization"]))  # the default's (auto: none)
    s0 = initial_state(model, params)
    state, rec = jax.jit(lambda s: _run_chunk(get_integrator("leapfrog"), model, params, s, res.info["dt"],
                                              res.info["n_steps"]))(s0)
    scale = float(np.max(np.abs(np.asarray(state.pw))))
    assert scale > 0
    assert float(np.max(np.abs(np.asarray(state.pw) - np.asarray(res.final.pw)))) <= 1e-8 * scale
    assert np.allclose(np.asarray(rec[0]), np.asarray(res.times), rtol=1e-13, atol=0)


def test_written_out_contractions_match_the_einsums():
    # The stencil (kernels) writes the small per-point contractions as d products and the sums over the K slots as one variadic
    # reduce of per-component gathers (XLA on CPU runs the einsums as batched dots, ~2-3x slower). Reference:
    # the plain einsum formulas. Same sums in another order: agreement to a few ulps of the O(10) values.
    rng = np.random.default_rng(1)
    P, K, n, d = 40, 9, 30, 2
    nbr = jnp.asarray(rng.integers(0, n, (P, K)))
    N, dN = jnp.asarray(rng.random((P, K))), jnp.asarray(rng.standard_normal((P, K, d)))
    volume, density = jnp.asarray(rng.random(P)), jnp.asarray(rng.standard_normal(P))
    stress, flux = jnp.asarray(rng.standard_normal((P, 2 * d, d))), jnp.asarray(rng.standard_normal((P, d)))
    u = jnp.asarray(rng.standard_normal((n, d)))
    st = Stencil(nbr, jnp.ones((P, K), bool), N, dN, n)

    def scatter_ref(vals):
        out = np.zeros((n,) + vals.shape[2:])
        np.add.at(out, np.asarray(nbr), np.asarray(vals))
        return out

    force_ref = scatter_ref(volume[:, None, None] * jnp.einsum("pij,pkj->pki", stress, dN))
    force = st.node_sums(divergences=(volume[:, None, None] * stress,))[0]
    assert np.abs(np.asarray(force) - force_ref).max() < 1e-12
    source_ref = scatter_ref(volume[:, None] * (N * density[:, None] + jnp.einsum("pkd,pd->pk", dN, flux)))
    source = st.weak_form(volume * density, volume[:, None] * flux)
    assert np.abs(np.asarray(source) - source_ref).max() < 1e-12
    (value, grad), = st.at_points(values_and_gradients=(u,))[0]
    value_ref = jnp.einsum("pk,pki->pi", N, u[nbr])
    assert np.abs(np.asarray(value) - np.asarray(value_ref)).max() < 1e-13
    assert np.abs(np.asarray(st.interpolate(u)) - np.asarray(value_ref)).max() < 1e-13
    assert np.abs(np.asarray(st.interpolate(u[:, 0])) - np.asarray(value_ref[:, 0])).max() < 1e-13
    grad_ref = jnp.einsum("pki,pkj->pij", u[nbr], dN)
    assert np.abs(np.asarray(grad) - np.asarray(grad_ref)).max() < 1e-13
    assert np.abs(np.asarray(st.gradient(u[:, 1])) - np.asarray(grad_ref[:, 1])).max() < 1e-13
    w = jnp.asarray(rng.standard_normal((n, d)))
    for got, field in zip(kernels.point_sums(None, dN, nbr, divergences=(u, w))[2], (u, w), strict=True):
        assert np.abs(np.asarray(got) - np.asarray(jnp.einsum("pkd,pkd->p", dN, field[nbr]))).max() < 1e-13
    pairs, (grad_w0,), (div_u,) = st.at_points(values_and_gradients=(u,), gradients=(w[:, 0],), divergences=(u,))
    assert np.abs(np.asarray(pairs[0][0]) - np.asarray(value_ref)).max() < 1e-13
    assert np.abs(np.asarray(pairs[0][1]) - np.asarray(grad_ref)).max() < 1e-13
    assert np.abs(np.asarray(grad_w0) - np.asarray(jnp.einsum("pkd,pk->pd", dN, w[nbr, 0]))).max() < 1e-13
    assert np.abs(np.asarray(div_u) - np.asarray(jnp.einsum("pkd,pkd->p", dN, u[nbr]))).max() < 1e-13


def test_sums_read_by_node_match_the_scatters():
    # kernels.by_node transposes the table by a sort; node_sums must give what the scatters give (same sums in
    # another order: a few ulps of the O(10) values), padded slots (mask False, N = ∇N = 0) included, and
    # flag a table wider than the width it is given.
    rng = np.random.default_rng(4)
    P, K, n, d = 50, 8, 40, 2
    nbr = rng.integers(0, n, (P, K))
    mask = rng.random((P, K)) < 0.8
    N = jnp.asarray(np.where(mask, rng.random((P, K)), 0.0))
    dN = jnp.asarray(np.where(mask[..., None], rng.standard_normal((P, K, d)), 0.0))
    nbr, mask = jnp.asarray(np.where(mask, nbr, 0)), jnp.asarray(mask)
    width = int(np.bincount(np.asarray(nbr)[np.asarray(mask)], minlength=n).max())
    table, overflow = kernels.by_node(N, dN, nbr, mask, n, width)
    assert table.width == width and not bool(overflow)
    w, g = jnp.asarray(rng.standard_normal(P)), jnp.asarray(rng.standard_normal(P))
    q = jnp.asarray(rng.standard_normal((P, d)))
    value, divergence, *gradient = kernels.node_sums(table, values=(w,), divergences=(q,), gradients=(g,))
    assert np.abs(np.asarray(value - kernels.scatter(N * w[:, None], nbr, n))).max() < 1e-13
    div_ref = kernels.scatter((dN * q[:, None, :]).sum(-1), nbr, n)
    assert np.abs(np.asarray(divergence - div_ref)).max() < 1e-13
    grad_ref = kernels.scatter(dN * g[:, None, None], nbr, n)
    assert np.abs(np.asarray(jnp.stack(gradient, -1) - grad_ref)).max() < 1e-13
    assert bool(kernels.by_node(N, dN, nbr, mask, n, width - 1)[1])


def test_the_two_stencils_give_the_same_sums():
    # The model picks the stencil once: scatter-add (scenes that re-map) or read by node (scenes that keep
    # their table). Every sum into nodes the physics asks for (lumped values, divergences of vectors and of
    # stacks of rows, gradients, the weak form of a scalar balance) must agree between them and with numpy's
    # add.at of the plain products (same sums in other orders: a few ulps of the O(10) values).
    rng = np.random.default_rng(5)
    P, K, n, d = 60, 8, 45, 2
    mask = rng.random((P, K)) < 0.8
    nbr = jnp.asarray(np.where(mask, rng.integers(0, n, (P, K)), 0))
    N = jnp.asarray(np.where(mask, rng.random((P, K)), 0.0))
    dN = jnp.asarray(np.where(mask[..., None], rng.standard_normal((P, K, d)), 0.0))
    mask = jnp.asarray(mask)
    width = int(np.bincount(np.asarray(nbr)[np.asarray(mask)], minlength=n).max())
    scatter = Stencil(nbr, mask, N, dN, n)
    by_node = NodeStencil(nbr, mask, N, dN, n, eqx.filter_jit(kernels.by_node)(N, dN, nbr, mask, n, width)[0])

    def add_at(vals):
        out = np.zeros((n,) + vals.shape[2:])
        np.add.at(out, np.asarray(nbr), np.asarray(vals))
        return out

    w1, w2, g = (jnp.asarray(rng.standard_normal(P)) for _ in range(3))
    q, T = jnp.asarray(rng.standard_normal((P, d))), jnp.asarray(rng.standard_normal((P, 3, d)))
    refs = (add_at(N * w1[:, None]), add_at(N * w2[:, None]), add_at(jnp.einsum("pkd,pd->pk", dN, q)),
            add_at(jnp.einsum("pmd,pkd->pkm", T, dN)), add_at(dN * g[:, None, None]))
    weak_ref = add_at(N * w1[:, None] + jnp.einsum("pkd,pd->pk", dN, q))
    @eqx.filter_jit  # compiled whole: op by op, the by-node sums took ~15 s in the suite
    def all_sums(st):
        # the gradients alone too, as the forces' pore-pressure part and the diffusion bound ask for them
        return (st.node_sums(values=(w1, w2), divergences=(q, T), gradients=(g,)), st.weak_form(w1, q),
                st.node_sums(gradients=(g,))[0])

    for st in (scatter, by_node):
        sums, weak, grad_alone = all_sums(st)
        assert [x.shape for x in sums] == [(n,), (n,), (n,), (n, 3), (n, d)]
        for got, ref in zip(sums, refs, strict=True):
            assert np.abs(np.asarray(got) - ref).max() < 1e-12
        assert np.abs(np.asarray(weak) - weak_ref).max() < 1e-12
        assert np.abs(np.asarray(grad_alone) - refs[-1]).max() < 1e-12


@pytest.mark.slow  # ~30 s; the column (never re-searched, read by node) is verified against Terzaghi by default
def test_a_scene_that_never_remaps_sums_by_node_with_the_result_of_the_scatters():
    # A scene that never re-maps reads its sums into nodes by node (kernels.node_sums); reference: the same
    # model with the scatters (by_node_width 0). Same sums in another order, 100 steps of the leapfrog with
    # the adaptive stabilization: pw measured 2.7e-16 of max|pw| apart (5.5e-16 after 200), 1e-12 leaves
    # room for the run's growth of round-off; the reverse-mode gradient of Σ pw² with respect to k (which
    # runs the transposed sums, scatters for the by-node ones) 2.6e-16 apart, bar 1e-10.
    import dataclasses

    scene, params = scenes.get("consolidation", height=2.0, spacing=0.25, width=1.0, remap_every=0)
    fast = build_model(scene, params, get_stabilization("adaptive"))
    plain = dataclasses.replace(fast, by_node_width=0)
    assert fast.by_node_width > 0

    def value_and_grad(model):
        def loss(k):
            p = params.replace(k=k)
            state, _ = _run_chunk(get_integrator("leapfrog"), model, p, initial_state(model, p), 1e-5, 100)
            return jnp.sum(state.pw**2), state.pw

        (_, pw), grad = jax.jit(jax.value_and_grad(loss, has_aux=True))(params.k)
        return pw, grad

    (a, ga), (b, gb) = value_and_grad(fast), value_and_grad(plain)
    scale = float(np.abs(np.asarray(b)).max())
    assert scale > 0
    assert float(np.abs(np.asarray(a - b)).max()) <= 1e-12 * scale
    assert float(gb) != 0 and abs(float(ga - gb)) <= 1e-10 * abs(float(gb))


@pytest.mark.slow  # ~40 s on 2 cores
def test_a_scene_that_never_searches_again_gets_no_spare_slots_and_the_same_result():
    # Without re-search the initial table is the only one, so K is exactly its largest count (no slack).
    # Reference: the same run with 50 % spare (padded) slots, which carry N = ∇N = 0: same sums plus zeros,
    # so agreement to round-off (1e-12 of max|pw| after 40 steps).
    def run(**opts):
        scene, params = scenes.get("consolidation", height=2.0, spacing=0.25, width=1.0, remap_every=0, **opts)
        model = build_model(scene, params, get_stabilization("adaptive"))
        state, _ = jax.jit(lambda s: _run_chunk(get_integrator("leapfrog"), model, params, s, 1e-5, 40))(
            initial_state(model, params))
        return state

    exact = run()
    need = int(np.asarray(exact.mask).sum(axis=1).max())
    assert exact.nbr.shape[1] == need
    padded = run(capacity=int(1.5 * need))
    assert padded.nbr.shape[1] == int(1.5 * need) > need
    scale = float(np.abs(np.asarray(padded.pw)).max())
    assert scale > 0
    assert float(np.abs(np.asarray(exact.pw) - np.asarray(padded.pw)).max()) <= 1e-12 * scale


def _graded_column():
    scene, params = scenes.get("consolidation", height=4.0, spacing=((3.0, 0.5), (1.0, 0.25)))
    model = build_model(scene, params, get_stabilization("adaptive"))
    return scene, params, model, initial_state(model, params)


def test_consistency_sweeps_reach_the_boundary_integrals():
    # Reference: the scene's boundary integrals b_a = ∮ N_a n dΓ (from the layout) and the partition of
    # unity. Raw LME gradients on the graded column miss Σ_P V ∇N_a = b_a by 1.3 % of max|b|; the Jacobi
    # sweeps contract that (measured 2e-4 after 16, 6e-7 after 200, 9e-15 after 800) to a fixed point where
    # it holds to round-off, while Σ_a ∇Ñ_a = 0 at every point holds after any number of sweeps.
    scene, params, model, s0 = _graded_column()
    _, _, raw, _ = shape_functions(model, params, s0.xp, s0.x, s0.lam, s0.nbr, s0.mask, search=False)
    b = jnp.asarray(scene.boundary)

    def miss(dN):
        total = kernels.scatter(s0.volume[:, None, None] * dN, s0.nbr, scene.n_nodes)
        return float(jnp.abs(total - b).max() / jnp.abs(b).max())

    assert miss(raw.dN) > 1e-2

    @jax.jit
    def sweep(xi):  # one compiled sweep, called 800 times (800 sweeps op by op took 36 s)
        return consistent_gradients(Stencil(s0.nbr, s0.mask, raw.N, raw.dN, scene.n_nodes), s0.volume, b, xi, 1)

    xi = jnp.zeros_like(s0.xi)
    for _ in range(800):
        xi = sweep(xi)[1]
    dN, _ = consistent_gradients(Stencil(s0.nbr, s0.mask, raw.N, raw.dN, scene.n_nodes), s0.volume, b, xi, 0)
    assert miss(dN) < 1e-12
    assert float(jnp.abs(dN.sum(axis=1)).max()) < 1e-12 * float(jnp.abs(dN).max())


def _sweep_then_apply(stencil, volume, boundary, xi, sweeps=1):
    """The straightforward correction: Jacobi sweeps on Σ V ∇Ñ(ξ) = b, then ∇Ñ from the updated ξ."""
    N, dN, nbr, n_nodes = stencil.N, stencil.dN, stencil.nbr, stencil.n_nodes
    m = kernels.scatter(N * volume[:, None], nbr, n_nodes)[:, None]
    base = kernels.scatter(volume[:, None, None] * dN, nbr, n_nodes)

    def correction(xi):
        return xi[nbr] - jnp.einsum("pk,pkd->pd", N, xi[nbr])[:, None, :]

    for _ in range(sweeps):
        xi = xi + (boundary - base - kernels.scatter(volume[:, None, None] * N[..., None] * correction(xi), nbr,
                                                  n_nodes)) / m
    return dN + N[..., None] * correction(xi), xi


def test_lagged_consistency_sweep_matches_sweep_then_apply(monkeypatch):
    # The fast path builds ∇Ñ with ξ from before its sweep (the sweep's residual is then the scatter of ∇Ñ
    # itself), i.e. one re-map behind the straightforward sweep-then-apply. Not round-off: ∇Ñ differs at the
    # level of the correction's own residual. Measured over 1000 leapfrog steps (50 re-maps) of the graded
    # column: pw differs by 3.9e-6 of max|pw| (the bound, 1e-4, leaves room for rounding across platforms),
    # and Σ V ∇Ñ misses b by 3.32e-5 (lagged) and 3.22e-5 (plain) of max|b|, down from 2e-4 at t = 0.
    scene, params, model, _ = _graded_column()
    dt = 0.8 * float(critical_time_step(scene, params))
    b = jnp.asarray(scene.boundary)

    def run():
        state = initial_state(model, params)
        state, _ = jax.jit(lambda s: _run_chunk(get_integrator("leapfrog"), model, params, s, dt, 1000))(state)
        total = kernels.scatter(state.volume[:, None, None] * state.dN, state.nbr, scene.n_nodes)
        return state, float(jnp.abs(total - b).max() / jnp.abs(b).max())

    fast, miss_fast = run()
    monkeypatch.setattr(kinematics, "consistent_gradients", _sweep_then_apply)
    plain, miss_plain = run()
    scale = float(jnp.abs(plain.pw).max())
    assert scale > 0
    assert float(jnp.abs(fast.pw - plain.pw).max()) <= 1e-4 * scale
    assert miss_fast < 1.1 * miss_plain and miss_plain < 5e-5


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_row_sums_derivatives_are_the_plain_sums_exactly_even_at_a_non_finite_primal(dtype):
    # kernels.row_sums' tangent divides by a one XLA cannot fold (a fusion guard for reverse mode): the
    # derivatives must be exactly those of jnp.sum (reference: the plain sum, bit for bit: x / 1 is exact), in
    # both precisions, and stay finite where the primal's first entry is not (a one built as 1 + 0·x[0, 0]
    # would make every tangent NaN there: 0·inf).
    rng = np.random.default_rng(3)
    a, b = (jnp.asarray(rng.standard_normal((7, 5)), dtype) for _ in range(2))
    ta, tb = (jnp.asarray(rng.standard_normal((7, 5)), dtype) for _ in range(2))
    for x in (a, a.at[0, 0].set(jnp.inf), a.at[0, 0].set(jnp.nan)):
        _, tangents = jax.jvp(lambda x, y: kernels.row_sums(x, y), (x, b), (ta, tb))
        for got, t in zip(tangents, (ta, tb), strict=True):
            assert np.array_equal(np.asarray(jax.jit(lambda t: jnp.sum(t, axis=1))(t)), np.asarray(got))
        _, (single,) = jax.jvp(lambda x: kernels.row_sums(x), (x,), (ta,))  # the path that sums two halves
        assert np.isfinite(np.asarray(single)).all()
        eps = float(jnp.finfo(dtype).eps)  # another summation order: a few ulps of the sum of magnitudes
        np.testing.assert_allclose(np.asarray(single), np.asarray(jnp.sum(ta, axis=1)), rtol=0,
                                   atol=8 * eps * float(jnp.abs(ta).sum(axis=1).max()))
    w = jnp.asarray(rng.standard_normal(7), dtype)
    grad = jax.jit(jax.grad(lambda x: jnp.sum(w * kernels.row_sums(x * x, x)[0])))(a)
    assert np.array_equal(np.asarray(grad), np.asarray(jax.jit(jax.grad(lambda x: jnp.sum(w * jnp.sum(x * x, 1))))(a)))
    # an empty table (no points): zero derivatives, as jnp.sum's, not an index error
    empty = jax.grad(lambda x: jnp.sum(kernels.row_sums(x)[0]))(jnp.zeros((0, 3), dtype))
    assert empty.shape == (0, 3)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="a CPU compiler option")
def test_top_level_programs_compile_without_ynnpack_fusions_and_nest_plainly():
    # kernels.jit (our chunk runners, least-squares steps) compiles with YNNPACK fusions off (slow at our
    # shapes: kernels.CPU_OPTIONS' measurements); called on tracers (a user's jax.jit) it traces a plain nested
    # jit (JAX refuses options there), and on concrete arrays inside a trace (a closure) it falls back to it.
    scene = scenes.column(otmjax.Params(), height=2.0, width=0.5, spacing=0.25, probe_depths=(1.0,), remap_every=1)
    init, step = otmjax.make_step(scene, otmjax.Params(), integrator="leapfrog", stabilization="adaptive")
    s0 = init()
    top = step.run(s0, 1e-4, 3)[0].pw
    from otmjax.adjoint import _jit_chunk

    assert _jit_chunk.tuned is not None  # the concrete call above ran the program with options
    traced = jax.jit(lambda s: step.run(s, 1e-4, 3))(s0)[0].pw
    closure = jax.jit(lambda: step.run(s0, 1e-4, 3))()[0].pw
    # the same formulas, fused differently: round-off apart (4e-20 of ~1e-4 Pa measured on a 400-point block)
    assert float(jnp.max(jnp.abs(top))) > 0
    for nested in (traced, closure):
        assert float(jnp.max(jnp.abs(top - nested))) <= 1e-10 * float(jnp.max(jnp.abs(top)))

    # the option's effect, on a (400, 27, 4) multiply-reduce of the reverse step
    def contract(a, b):
        return jnp.sum(a * b, axis=2)

    a = jnp.linspace(0.0, 1.0, 400 * 27 * 4).reshape(400, 27, 4)
    assert kernels.jit(contract).lower(a, a).compile().compiled.as_text().count("__ynn_fusion") == 0
    assert np.allclose(kernels.jit(contract)(a, a), np.sum(np.asarray(a) ** 2, axis=2), rtol=1e-15, atol=0)
    if eqx.filter_jit(contract).lower(a, a).compile().compiled.as_text().count("__ynn_fusion") == 0:
        pytest.skip("this XLA makes no YNNPACK fusion of it even plainly: the option is moot here")

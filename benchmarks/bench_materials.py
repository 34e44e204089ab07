"""Cost of one stress evaluation per material point for each constitutive law (float64, 3×3 F).

Run `python -m benchmarks.bench_materials`; writes benchmarks/results/materials.json and prints a table.
Each law is jitted and vectorized over `POINTS` points; times are the median of `REPEATS` runs after a
warm-up (and the fastest run, steadier on a shared machine), compile time (lower + compile) apart. "forward" is `stress`; "forward + vjp" is stress and its
pull-back to (params, F, history), what a gradient through a run pays per point and step. The spectral
rows compare the tensor logarithm by the Jacobi eigensolver of `otmjax.materials` with one built on
`jnp.linalg.eigh`. Deformations: F = I + 0.02·N(0, 1) per entry, which puts Drucker–Prager points in
the elastic, cone and apex regions (the cost is branch-free: every point evaluates all three).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.harness import machine, parser, timed, write_results
from otmjax.materials import DruckerPrager, EhlersEipper, NeoHookean, log_spd

jax.config.update("jax_enable_x64", True)

POINTS = 10**5
REPEATS = 7


class Params(eqx.Module):
    """The fields the laws read (column and cut values of the order of Navas et al. 2023)."""

    E: jax.Array = eqx.field(default=4.0e6, converter=jnp.asarray)
    nu: jax.Array = eqx.field(default=0.2857, converter=jnp.asarray)
    n0: jax.Array = eqx.field(default=0.363, converter=jnp.asarray)
    cohesion: jax.Array = eqx.field(default=2.0e4, converter=jnp.asarray)
    phi: jax.Array = eqx.field(default=20.0, converter=jnp.asarray)
    psi: jax.Array = eqx.field(default=0.0, converter=jnp.asarray)
    hardening: jax.Array = eqx.field(default=1.0e5, converter=jnp.asarray)


def _timed(fn, *args):
    c, med, runs, _ = timed(fn, *args, repeats=REPEATS)
    return c, med, runs


def _eigh_log(A):
    w, V = jnp.linalg.eigh(A)
    return jnp.einsum("...ia,...a,...ja->...ij", V, jnp.log(w), V)


def _row(name, fn, *args):
    compile_s, median_s, runs = _timed(fn, *args)
    return {
        "case": name,
        "us_per_point": median_s / POINTS * 1e6,
        "min_us_per_point": min(runs) / POINTS * 1e6,
        "median_s": median_s,
        "runs_s": runs,
        "compile_s": compile_s,
    }


def main(argv=None) -> None:
    parser(__doc__).parse_args(argv)
    rng = np.random.default_rng(0)
    F = np.eye(3) + 0.02 * rng.standard_normal((POINTS, 3, 3))
    F_plane = F.copy()
    F_plane[:, 2, :] = F_plane[:, :, 2] = 0.0
    F_plane[:, 2, 2] = 1.0
    F, F_plane = jnp.asarray(F), jnp.asarray(F_plane)
    params = Params()
    rows = []
    cases = [
        ("NeoHookean", NeoHookean(), F),
        ("EhlersEipper", EhlersEipper(), F),
        ("DruckerPrager", DruckerPrager(), F),
        ("DruckerPrager(in_plane=True), plane F", DruckerPrager(in_plane=True), F_plane),
    ]
    for law_name, law, F_case in cases:
        history = law.init_history(POINTS, jnp.float64)

        def forward(params, F, history, law=law):
            return law.stress(params, F, F, history)

        def forward_and_vjp(params, F, history, law=law):
            out, pull_back = jax.vjp(lambda p, f, h: law.stress(p, f, f, h)[0], params, F, history)
            return out, pull_back(jnp.ones_like(out))

        rows.append(_row(f"{law_name} forward", forward, params, F_case, history))
        rows.append(_row(f"{law_name} forward + vjp", forward_and_vjp, params, F_case, history))
    B = F @ jnp.swapaxes(F, -1, -2)
    rows.append(_row("tensor log, Jacobi (log_spd)", log_spd, B))
    rows.append(_row("tensor log, jnp.linalg.eigh", _eigh_log, B))

    meta = machine()  # the machine is shared: timings scale with its load average
    write_results("materials", {"machine": meta, "points": POINTS, "dtype": "float64", "repeats": REPEATS,
                                "rows": rows})
    print(f"{POINTS} points, float64, {meta['device_kind']}, median of {REPEATS} runs, "
          f"load {meta['load_average'][0]:.1f}")
    print(f"{'case':52s} {'us/point':>9s} {'min':>9s} {'compile s':>10s}")
    for row in rows:
        print(
            f"{row['case']:52s} {row['us_per_point']:9.4f} {row['min_us_per_point']:9.4f} {row['compile_s']:10.2f}"
        )


if __name__ == "__main__":
    main()

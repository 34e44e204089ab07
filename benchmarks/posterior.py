"""The NUTS posterior (``otmjax.posterior.sample_posterior``, blackjax) against the linearized least-squares
interval on the calibration column of tests/test_calibrate.py (150 steps, noise σ = 1 % of the load on
its three pw probes, 447 data), with its cost:

- ``near-linear``: k alone. The posterior of log k is narrow, pw is linear in log k over it: the two must
  agree (the issue's bar: mean and spread within 20 %).
- ``undetermined``: k and τ0 with the stabilization off, so τ0 does not enter the model. Least squares
  can say only that τ0 is not determined (JᵀJ singular); the posterior of τ0 is its prior,
  uniform(0.1, 1) (sd 0.26), while k's stays what the data give.

    python -m benchmarks.posterior          (about 10 minutes on 2 cores)
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

from benchmarks.harness import parser, stopwatch, write_results

jax.config.update("jax_enable_x64", True)


def case(name, fit, sim_kwargs, prior=None, bounds=None):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from test_calibrate import DT, SCENE, T_END, TRUE

    from otmjax.calibrate import calibrate
    from otmjax.posterior import sample_posterior
    from otmjax.sweep import traced_run

    kw = {"dt": DT, **sim_kwargs}
    res = jax.jit(lambda k: traced_run(SCENE, TRUE.replace(k=k), t_end=T_END, **kw))(TRUE.k)
    sigma = 0.01 * float(TRUE.load)
    rng = np.random.default_rng(5)
    data = {n: (np.asarray(res.times), np.asarray(r["pw"]) + sigma * rng.standard_normal(res.times.shape))
            for n, r in res.probes.items()}
    noise = {n: sigma for n in data}
    start = TRUE.replace(k=TRUE.k / 3, tau0=0.3) if "tau0" in fit else TRUE.replace(k=TRUE.k / 3)
    clock = stopwatch()
    ls = calibrate(SCENE, start, data, fit=fit, steps=30, method="levenberg-marquardt", noise=noise, tol=1e-8,
                   sim_kwargs=kw, bounds=bounds)
    ls_s = clock()
    post = sample_posterior(SCENE, ls.params, data, fit=fit, noise=noise, samples=400, warmup=200,
                            sim_kwargs=kw, prior=prior)
    print(ls.confidence.report, post.report, sep="\n", flush=True)
    row = {"case": name, "data": int(sum(v[0].size for v in data.values())), "least_squares_s": ls_s,
           "nuts_s": post.wall_time_s, "gradient_evaluations": post.gradient_evaluations,
           "acceptance": post.acceptance, "divergences": post.divergences}
    for f in fit:
        se = ls.confidence.standard_errors[f]
        row[f] = {"least_squares": float(ls.params.get(f)), "standard_error": se,
                  "interval": list(ls.confidence.intervals[f]), "posterior_mean": post.mean[f],
                  "posterior_sd": post.sd[f], "posterior_interval": list(post.intervals[f]),
                  "sd_ratio": post.sd[f] / se if np.isfinite(se) and se > 0 else None,
                  "mean_shift_in_se": (post.mean[f] - float(ls.params.get(f))) / se if np.isfinite(se) and se > 0 else None}
    return row


def main(argv=None):
    parser(__doc__).parse_args(argv)
    rows = [case("near-linear", ("k",), {}),
            case("undetermined", ("k", "tau0"), {"stabilization": "none"}, prior={"tau0": ("uniform", 0.1, 1.0)},
                 bounds={"tau0": (0.1, 1.0)})]
    write_results("posterior", {"rows": rows, "notes": __doc__})


if __name__ == "__main__":
    main()

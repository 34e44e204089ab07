"""Damping as a policy (``otmjax.damping``): its speed-up to a steady state and its bias on consolidation.

Two runs of the D.1 Terzaghi column (10 m, 0.25 m spacing, E = 30 MPa, k = 1e-3 m/s, Kw = 1e8 Pa, 5 kPa):

- **steady state**: every node drained (pw = 0: the skeleton alone) under a load applied in 10 ms.
  Undamped, the leapfrog keeps the column ringing; the steady state is the static settlement q H / D.
  Measured: the time after which the top settlement stays within 1 % of it, per policy, up to 2 s.
- **bias**: the consolidation itself, load applied in 50 ms, to T_v = 0.3 (9.7 s); the pw profile's
  relative L2 error against Terzaghi's quasi-static solution (``terzaghi_reference``) at 1 s and at the
  end, per policy: what the damping costs in accuracy once the waves are gone.

Policies: none; local (Cundall) 0.8; Rayleigh mass-proportional with ξ = 1 at the first dry mode;
Rayleigh with ξ = 5 % at the first mode and at the grid's top frequency.

    python -m benchmarks.damping       # ~3 min on 2 cores -> results/damping.json, figures/damping.png
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import numpy as np

from benchmarks.harness import parser, stopwatch, write_results

FIGURES = Path(__file__).parent / "figures"


def _policies(f1, f_top):
    from otmjax.damping import Local, Rayleigh

    return {
        "none": None,
        "local 0.8": Local(0.8),
        "mass, ξ = 1 at f1": Rayleigh(mass=2 * 2 * math.pi * f1),
        "Rayleigh 5 % at f1 and f_top": Rayleigh.from_ratio(0.05, f1, f_top),
    }


def main(argv=None):
    parser(__doc__).parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import otmjax
    from otmjax import scenes
    from otmjax.analytic import constrained_modulus, mixture_density
    from otmjax.loads import Ramp
    from otmjax.plotting import depth_profile, field_profile
    from otmjax.scenes.column import terzaghi_reference

    def top_settlement(model, params, s):
        return -s.u[:, 1].min()

    rows = []
    scene, params = scenes.get("terzaghi", load_history=Ramp(0.01), t_end=2.0, probe_depths=())
    dry = dataclasses.replace(scene, drained=np.ones(scene.n_nodes, bool))
    d = float(constrained_modulus(float(params.E), float(params.nu)))
    rho = float(mixture_density(float(params.n0), float(params.rho_s), float(params.rho_w)))
    height = float(np.ptp(scene.nodes[:, 1]))
    static = float(params.load) * height / d
    f1 = math.sqrt(d / rho) / (4 * height)
    dt_crit = otmjax.critical_time_step(dry, params)
    f_top = 1 / (math.pi * dt_crit)  # ω_max = 2/dt_crit
    histories = {}
    for name, damping in _policies(f1, f_top).items():
        clock = stopwatch()
        res = otmjax.simulate(dry, params, t_end=2.0, integrator=otmjax.Leapfrog(damping=damping),
                              stabilization="none", saveat=otmjax.SaveAt(every=20, fn=top_settlement), chunk=5000)
        t, w = np.asarray(res.times), np.asarray(res.saved)
        off = np.abs(w / static - 1) > 0.01
        settled = float(t[np.nonzero(off)[0][-1] + 1]) if off[-1] == 0 and off.any() else (0.0 if not off.any() else None)
        histories[name] = (t, w / static)
        rows.append({"case": "steady state (dry column)", "policy": name, "settled_within_1pct_at_s": settled,
                     "final_settlement_over_static": float(w[-1] / static), "wall_s": clock()})
        print(rows[-1], flush=True)

    scene, params = scenes.get("terzaghi", load_history=Ramp(0.05), snapshot_times=(1.0,), probe_depths=())
    for name, damping in _policies(f1, f_top).items():
        clock = stopwatch()
        res = otmjax.simulate(scene, params, integrator=otmjax.Leapfrog(damping=damping), chunk=5000)
        row = {"case": "consolidation bias (Terzaghi)", "policy": name, "wall_s": clock()}
        for snap in res.snapshots:  # at 1 s and at t_end
            depth, _ = depth_profile(scene, snap)
            depth, pw = field_profile(scene, params, snap, depth)
            ref = terzaghi_reference(scene, params, depth, snap["t"])
            row[f"l2_error_at_{snap['t']:.3g}s"] = float(np.linalg.norm(pw - ref) / np.linalg.norm(ref))
        rows.append(row)
        print(rows[-1], flush=True)

    write_results("damping", {"static_settlement_m": static, "f1_hz": f1, "f_top_hz": f_top, "rows": rows})
    _figure(histories)


def _figure(histories):
    from otmjax.plotting import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, (t, w) in histories.items():
        ax.plot(t, w, label=name, lw=1)
    ax.axhspan(0.99, 1.01, color="0.85", label="±1 % of static")
    ax.set(xlabel="t [s]", ylabel="top settlement / static", title="Dry column under a step load: damping policies")
    ax.legend(fontsize=8)
    fig.tight_layout()
    FIGURES.mkdir(exist_ok=True)
    fig.savefig(FIGURES / "damping.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()

"""Command line: ``otmjax run SCENE ...``, ``otmjax calibrate SCENE --data FILE.h5 ...`` (see ``--help``)."""

from __future__ import annotations

import argparse
import ast
import math
import signal
import sys


def _scene_lines() -> str:
    from .scenes import describe, names

    return "scenes:\n" + "\n".join(f"  {name:15s} {describe(name)}" for name in names())


class _Help(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown after each option that has one; the scene list kept as written."""

    def _get_help_string(self, action):
        if action.default in (None, False, []):
            return action.help
        return super()._get_help_string(action)


def _parser():
    from . import __version__

    fmt = _Help
    p = argparse.ArgumentParser(prog="otmjax", description="Explicit stabilized u-pw OTM solver for saturated soils",
                                epilog=_scene_lines(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"otmjax {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("scenes", help="list the built-in scenes with a line each")
    r = sub.add_parser("run", help="run a scene", formatter_class=fmt, epilog=_scene_lines())
    r.add_argument("scene", help="scene name (see below) or a scene file FILE.toml (otmjax.scenefile)")
    r.add_argument("--t-end", type=float, default=None, help="simulated time [s] (default: the scene's; absolute "
                   "when resuming)")
    r.add_argument("--integrator", default=None, help="leapfrog | predictor-corrector (default: leapfrog, or "
                   "the scene file's)")
    r.add_argument("--stabilization", default=None, help="auto | adaptive | plastic | local | local-linear | projection | stable-pairing | dme | "
                   "none (default: auto, chosen per scene and said in the summary, or the scene file's)")
    r.add_argument("--unstabilized", action="store_true", help="stabilization none with the default integrator")
    r.add_argument("--tau0", type=float, default=None, help="stabilization factor τ0 of α = τ0 h/(ρ Vc)")
    r.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a Params field or a scene option (repeatable), e.g. --set k=1e-12")
    r.add_argument("--dt-factor", type=float, default=None, help="time step as a fraction of the CFL bound, or the "
                   "scene file's (default: 0.8)")
    r.add_argument("--dt", type=float, default=None, help="time step [s] (instead of --dt-factor)")
    r.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    r.add_argument("--out", default=None, help="write the result to this HDF5 file")
    r.add_argument("--xdmf", action="store_true",
                   help="also write XDMF next to --out (FILE.xdmf: points, FILE.nodes.xdmf: nodes) for ParaView, meshio")
    r.add_argument("--plot", default=None,
                   help="draw pw along depth (columns) or the pw (and εᵖ) field with the probe histories to this PNG")
    r.add_argument("--save-state", default=None, metavar="FILE.h5",
                   help="write the final state here, to go on later with --resume")
    r.add_argument("--resume", default=None, metavar="FILE.h5",
                   help="go on from a state written by --save-state (its scene, params and dtype must match)")
    r.add_argument("--force", action="store_true", help="overwrite existing output files")
    r.add_argument("--record-every", type=int, default=None,
                   help="record the probes every N steps (default: every step, or fewer to keep 10^5 records)")
    r.add_argument("--warn-steps", type=float, default=1e7, help="warn before a run of more steps than this")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_calibrate_parser(sub)
    k = sub.add_parser("check", help="validate a scene file without running it")
    k.add_argument("file", help="FILE.toml (see otmjax.scenefile)")
    return p


MAX_RECORDS = 100_000  # the CLI's default cap on recorded steps: ~15 MB for six probes in float64


def _outputs(args):
    """Check every output path before the first step (OutputPathError names the path)."""
    from pathlib import Path

    from .io import check_output

    named = [(args.out, "--out"), (args.plot, "--plot"), (args.save_state, "--save-state")]
    if args.xdmf:
        named += [(str(Path(args.out).with_suffix(suffix)), "--xdmf") for suffix in (".xdmf", ".nodes.xdmf")]
    seen = {}
    for path, what in named:
        if path:
            check_output(path, overwrite=args.force, what=what)
            key = Path(path).resolve()
            if key in seen:
                raise ValueError(f"{what} and {seen[key]} name the same file {path!r}; name two files")
            seen[key] = what


def main(argv=None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # a second Ctrl-C (the first stops a run and keeps its results)
        print("\notmjax: aborted", file=sys.stderr)
        return 130


def _main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "scenes":
        print(_scene_lines())
        return 0
    if args.command == "calibrate":
        return _calibrate(args)
    if args.command == "check":
        return _check(args.file)
    if args.xdmf and not args.out:
        parser.error("--xdmf writes next to --out: pass --out FILE.h5")
    import jax

    jax.config.update("jax_enable_x64", args.dtype == "float64")

    from . import SaveAt, simulate, stabilization
    from .io import load_checkpoint

    overrides = {} if args.tau0 is None else {"tau0": args.tau0}
    try:
        overrides.update(_assignment(text) for text in args.set)
        scene, params, run = _scene(args.scene, overrides)
        for key in ("t_end", "dt", "dt_factor", "integrator", "stabilization", "record_every"):
            if getattr(args, key) is None and key in run:
                setattr(args, key, run[key])  # the scene file's, where the command line says nothing
        args.integrator = args.integrator or "leapfrog"
        args.dt_factor = 0.8 if args.dt_factor is None else args.dt_factor
        _outputs(args)
        start = load_checkpoint(args.resume) if args.resume else None
        stab = "none" if args.unstabilized else (args.stabilization or stabilization.DEFAULT)
        # a τ0 the run would not use (--tau0, --set tau0=..., --set tau0@layer=...) is refused, not ignored
        stabilization.refuse_unused_tau0(list(overrides), scene, {"stabilization": stab, "integrator": args.integrator},
                                         "the command line (--tau0 or --set)")
        if args.record_every is None:
            t_end = scene.t_end if args.t_end is None else args.t_end
            record_every = _record_every(scene, params, args, t_end - (0.0 if start is None else start.state.t))
        else:
            record_every = args.record_every
        # a scene with prescribed nodes records the reaction on them with the probes (/saved/reaction)
        fn = _reaction if scene.prescribed is not None else None
        res = simulate(scene, params, t_end=args.t_end, dt=args.dt, dt_factor=args.dt_factor,
                       integrator=args.integrator, stabilization=stab, progress=not args.quiet,
                       dtype=args.dtype, initial_state=start, saveat=SaveAt(every=record_every, fn=fn),
                       warn_steps=int(args.warn_steps) if math.isfinite(args.warn_steps) else None)
    except ValueError as err:
        print(f"otmjax: error: {err}", file=sys.stderr)
        return 2
    _summary(scene, params, stab, res)
    try:
        _write_outputs(args, scene, params, res)
    except (ValueError, OSError) as err:  # checked before the run; what changed since (disk full, ...) is said
        print(f"otmjax: error: writing the results: {err}", file=sys.stderr)
        return 2
    if res.info["interrupted"] is not None:
        return 128 + int(getattr(signal, res.info["interrupted"]["signal"]))  # 130 for SIGINT, 143 for SIGTERM
    return 1 if res.info["diverged_at"] is not None else 0


def _scene(name: str, overrides: dict):
    """(scene, params, run options) of a built-in scene with overrides, or of a scene file (whose --set
    may name Params fields and region values: k, k@clay)."""
    from . import scenes

    if not name.lower().endswith(".toml"):
        scene, params = scenes.get(name, **overrides)
        return scene, params, {}
    from .scenefile import load

    scene, params, run = load(name)
    if overrides:
        params = params.replace(**{key: float(value) for key, value in overrides.items()})
    return scene, params, run


def _check(path: str) -> int:
    """``otmjax check FILE.toml``: the file read and the scene built (no compute), or the error."""
    from .scenefile import SceneFileError, describe, load

    try:
        scene, params, run = load(path)
    except (SceneFileError, ValueError, TypeError) as err:  # a SceneFileError names table and key
        print(f"otmjax: error: {err}", file=sys.stderr)
        return 2
    print(describe(scene, params, run))
    print(f"{path}: ok")
    return 0


def _reaction(model, params, state) -> dict:
    from .step import reaction_force

    return {"reaction": reaction_force(model, params, state)}


def _record_every(scene, params, args, duration) -> int:
    """The cadence that keeps at most ``MAX_RECORDS`` records (1 for runs shorter than that)."""
    from .timestep import critical_time_step

    dt = args.dt or args.dt_factor * critical_time_step(scene, params)
    if not (duration > 0 and math.isfinite(duration) and dt > 0):
        return 1  # simulate says what is wrong with them
    return max(1, math.ceil(duration / dt / MAX_RECORDS))


def _summary(scene, params, stab, res) -> None:
    """What the run did, in a few lines; a diverged or interrupted run's report once, on stderr."""
    import numpy as np

    info = res.info
    status = ("diverged" if info["diverged_at"] is not None
              else "interrupted" if info["interrupted"] is not None else "completed")
    print(f"{scene.name}: {info['steps_run']}/{info['n_steps']} steps of dt = {info['dt']:.4g} s in "
          f"{info['wall_time_s']:.2f} s ({info['integrator']}, {info['stabilization']}): {status}")
    if info.get("stabilization_choice"):
        print(f"stabilization auto -> {info['stabilization_choice']}")
    last = res.snapshots[-1] if res.snapshots else None
    if last is not None:
        pw = last["points_pw"]
        print(f"t = {last['t']:.4g} s: pw at the points max {np.max(pw):.4g} Pa, min {np.min(pw):.4g} Pa")
    for name, rec in res.probes.items():
        print(f"  probe {name}: pw = {float(rec['pw'][-1]):.6g} Pa")
    if "reaction" in res.saved and len(res.times):
        force = np.asarray(res.saved["reaction"][-1])
        print(f"  reaction on the prescribed nodes at t = {float(res.times[-1]):.4g} s: {force.tolist()} N/m")
    unit = "N/m" if scene.dim == 2 else "N"
    for name, rec in res.plates.items():
        print(f"  plate {name}: displacement {float(rec['displacement'][-1]):.6g} m, force {float(rec['force'][-1]):.6g} {unit}")
    for name, force in res.reactions.items():
        print(f"  reaction of {name}: {np.asarray(force[-1]).round(6).tolist()} {unit} (the soil on its support)")
    if info["report"]:
        print(f"otmjax: the run {info['report']}", file=sys.stderr)


def _write_outputs(args, scene, params, res) -> None:
    """Every requested file, each written whole (a temporary file renamed) or not at all."""
    from . import scenes
    from .io import atomic_path, save_state, write_h5, write_xdmf
    from .plotting import plot_overview, plot_profile

    if args.out:
        write_h5(args.out, res, params=params, scene=scene, overwrite=args.force)
        print(f"wrote {args.out}")
        if args.xdmf:
            print("wrote " + ", ".join(map(str, write_xdmf(args.out, overwrite=args.force).values())))
    if args.save_state:
        save_state(args.save_state, res.final, scene=scene, params=params, info=res.info, overwrite=args.force)
        print(f"wrote {args.save_state} (go on with --resume {args.save_state} --t-end T)")
    if args.plot and res.snapshots:
        with atomic_path(args.plot, overwrite=args.force, what="--plot") as tmp:
            if scene.name in ("consolidation", "terzaghi") or scene.name.startswith("column"):
                ref = lambda z, t: scenes.terzaghi_reference(scene, params, z, t)
                plot_profile(tmp, scene, params, res, reference=ref)
            else:
                plot_overview(tmp, scene, res)
        print(f"wrote {args.plot}")


def _assignment(text: str):
    """``NAME=VALUE`` as (name, value): a Python literal (number, tuple, ...) or else the string itself."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise ValueError(f"--set {text!r}: expected NAME=VALUE")
    try:
        return name, float(value) if value.strip().lower() in ("nan", "inf", "-inf", "+inf") else ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name, value


def _add_calibrate_parser(sub):
    c = sub.add_parser("calibrate", help="fit Params fields to probe pore-pressure histories in an HDF5 file")
    c.add_argument("scene", help="scene name; the scene (with --set) must be the one the data was recorded on")
    c.add_argument("--data", required=True, help="HDF5 file from `otmjax run --out` / otmjax.io.write_h5, or a CSV "
                   "file: header t,<series>,... (series: a probe name for pw, PROBE:settlement, PROBE:ux ...)")
    c.add_argument("--fit", default="k", help="comma-separated Params fields to fit, k@clay for a region's "
                   "(default k; tau0 only where the run is stabilized)")
    c.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                   help="starting value of a fitted field (repeatable; default: the scene's value)")
    c.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a Params field or a scene option (repeatable), e.g. --set height=2.0")
    c.add_argument("--bounds", action="append", default=[], metavar="NAME=LOW:HIGH",
                   help="keep a fitted field within [LOW, HIGH] (either side may be empty)")
    c.add_argument("--probes", default=None, help="comma-separated probe names (default: all in the file)")
    c.add_argument("--weight", action="append", default=[], metavar="SERIES=W",
                   help="weight of a data series in the loss (repeatable; default 1)")
    c.add_argument("--steps", type=int, default=200, help="optimizer steps (default 200)")
    c.add_argument("--dt", type=float, default=None, help="time step [s] for CSV data (needed to fit E, nu, n0, "
                   "rho_s, Kw: they move the CFL bound; an HDF5 file gives its run's)")
    c.add_argument("--lr", type=float, default=None, help="Adam learning rate in log space (default 0.2)")
    c.add_argument("--tol", type=float, default=None, help="stop once no field changes by more than this")
    c.add_argument("--method", default="adam", choices=["adam", "levenberg-marquardt", "gauss-newton"],
                   help="Adam (optax) or least squares (optimistix), which also reports confidence intervals")
    c.add_argument("--gradient", default="auto", choices=["auto", "forward", "reverse"],
                   help="the gradient (Adam) or Jacobian (least squares) by forward or reverse mode (default auto: "
                   "forward up to 4 fields for Adam, up to 4 x the residuals for least squares: a backward pass costs ~4 "
                   "tangents)")
    c.add_argument("--noise", action="append", default=[], metavar="SERIES=SIGMA",
                   help="the data's noise standard deviation of a series (least squares; default: estimated)")
    c.add_argument("--out", default=None, help="write the fitted values, histories (and confidence) to this JSON "
                   "file, or HDF5 when it ends in .h5")


def _calibrate(args) -> int:
    """``otmjax calibrate``: fit, print start / fitted (/ recorded, when the file says) values, write JSON."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import json

    import optax

    from .calibrate import calibrate, default_optimizer, read_series_csv
    from .io import read_h5

    try:
        scene, params, run = _scene(args.scene, dict(_assignment(text) for text in args.set))
        params = params.replace(**dict(_assignment(text) for text in args.start))
        fit = tuple(name.strip() for name in args.fit.split(",") if name.strip())
        bounds = dict(_bound(text) for text in args.bounds)
        if str(args.data).lower().endswith(".csv"):
            data = read_series_csv(args.data)
            if args.probes:
                data = {name: data[name] for name in args.probes.split(",") if name in data}
            recorded = None
            sim_kwargs = {key: run[key] for key in ("dt", "integrator", "stabilization") if key in run}
            if args.dt is not None:
                sim_kwargs["dt"] = args.dt
        else:
            recorded = read_h5(args.data)
            data, sim_kwargs = _recorded_data(recorded, scene, args)
        weights = dict(_weight(text) for text in args.weight)
        optimizer = default_optimizer() if args.lr is None else optax.adam(args.lr, b1=0.5)
        noise = dict(_weight(text, "--noise") for text in args.noise)
        result = calibrate(scene, params, data, fit=fit, optimizer=optimizer, steps=args.steps, bounds=bounds,
                           sim_kwargs=sim_kwargs, tol=args.tol, weights=weights, method=args.method, noise=noise,
                           gradient=args.gradient)
    except (ValueError, TypeError, OSError, KeyError) as err:  # TypeError: an option the builder does not take
        print(f"otmjax: error: {err}", file=sys.stderr)
        return 2
    losses = result.loss_history
    print(f"{scene.name}: fitted {', '.join(fit)} to {len(data)} series of {args.data} in "
          f"{result.info['steps_run']} steps ({result.info['wall_time_s']:.1f} s); loss {losses[0]:.4g} -> "
          f"{losses[result.info['best_step']]:.4g} (step {result.info['best_step']})")
    truth = recorded.attrs.get("params", {}) if recorded is not None else {}
    for name in fit:
        line = f"  {name}: start {float(params.get(name)):.6g}  fitted {float(result.params.get(name)):.6g}"
        print(line + (f"  (recorded with {truth[name]:.6g})" if name in truth else ""))
    conf = result.confidence
    if conf is not None:
        print("  " + conf.report.replace("\n", "\n  "))
    if result.report:
        print(f"stopped early: {result.report}", file=sys.stderr)
    if args.out and str(args.out).lower().endswith((".h5", ".hdf5")):
        result.write_h5(args.out, start=params)
        print(f"wrote {args.out}")
    elif args.out:
        summary = {"scene": scene.name, "data": str(args.data), **result.summary(params)}
        with open(args.out, "w") as f:
            json.dump(summary, f, indent=1)
        print(f"wrote {args.out}")
    return 1 if result.report else 0


def _recorded_data(recorded, scene, args):
    """(data, sim_kwargs) from a run's HDF5 file: its probes' pw, and the dt / integrator / stabilization
    it was recorded with."""
    if recorded.attrs.get("scene", scene.name) != scene.name:
        raise ValueError(f"{args.data} was recorded on scene {recorded.attrs['scene']!r}, not {scene.name!r}: "
                         f"calibrate against the scene it was recorded on (otmjax calibrate "
                         f"{recorded.attrs['scene']} --data {args.data})")
    names = args.probes.split(",") if args.probes else list(recorded.probes)
    missing = sorted(set(names) - set(recorded.probes))
    if missing:
        raise ValueError(f"{args.data} has no probe(s) {missing}; it has {sorted(recorded.probes)}")
    data = {name: (recorded.time, recorded.probes[name]["pw"]) for name in names}
    sim_kwargs = {key: recorded.attrs[key] for key in ("dt", "integrator", "stabilization") if key in recorded.attrs}
    return data, sim_kwargs


def _weight(text: str, flag: str = "--weight"):
    """``SERIES=W`` as (series, w); series names hold '=' themselves (z=1), so the last one splits."""
    name, sep, value = text.rpartition("=")
    try:
        if not (sep and name):
            raise ValueError
        return name, float(value)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected SERIES=VALUE with a number, e.g. z=1=2.0") from None


def _bound(text: str):
    """``NAME=LOW:HIGH`` as (name, (low or None, high or None))."""
    name, sep, value = text.partition("=")
    low, colon, high = value.partition(":")
    if not (sep and colon and name):
        raise ValueError(f"--bounds {text!r}: expected NAME=LOW:HIGH")
    return name, tuple(float(v) if v.strip() else None for v in (low, high))


if __name__ == "__main__":
    raise SystemExit(main())

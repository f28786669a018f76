"""Command line: ``jaxsph run SCENE``, ``jaxsph list``, ``jaxsph render DIR`` (also
``python -m jaxsph``).

    jaxsph run dam_break --out runs/dam_break
    jaxsph run taylor_green --t-end 0.5 --set nx=32 --set nu=0.02 --out runs/tgv
    jaxsph list
    jaxsph render runs/dam_break --field pressure

``--set key=value`` sets a scene argument (``nx``, ``dx``, ``reynolds``, ...), a `Params` leaf
(``nu``, ``alpha``, ``dt``, ...) or a `Model` field (``kernel``, ``viscosity``, ...); a scene
argument wins over a leaf of the same name, and a name that is both a `Params` leaf and a
`Model` field (``gravity``) must say which with ``params.`` or ``model.``
(``--set model.gravity=False``, ``--set params.gravity=[0,-9.81]``). Values are Python literals
(numbers, strings, True/False, lists; also inf and nan). ``--set model.scheme=dfsph`` on a
scene that takes a ``scheme`` argument (the dam break, the tank) makes the scene's DFSPH
model rather than changing the scheme of its WCSPH one. A run writes ``trajectory.h5``, a
ParaView series ``vtu/frame.pvd``, PNG snapshots and ``movie.mp4`` to the output folder and
prints a one-line summary. A folder that holds an earlier run is refused unless
``--overwrite`` (which removes that run's files first) or ``--checkpoint`` resumes it.

Exit status: 0 for a run that ended ok, 1 for a run that failed (its message is printed and
kept in ``trajectory.h5``), 2 for bad arguments (one ``jaxsph: error:`` line), 130 after Ctrl-C
(one line saying where the run stopped and how to resume it).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import glob
import inspect
import math
import os
import shutil
import sys
import time

import numpy as np

__all__ = ["SCENES", "main"]


def _t_end_dam_break(scene):
    return 5.0 * scene.meta["time_scale"]


# Scene name -> (default end time of a run, as a function of the scene; frames).
SCENES = {
    "taylor_green": (lambda s: 1.0, 21),
    "poiseuille": (lambda s: 1.0, 21),
    "couette": (lambda s: 1.0, 21),
    "hydrostatic_tank": (lambda s: 3.0, 31),
    "lid_driven_cavity": (lambda s: 15.0, 31),
    "dam_break": (_t_end_dam_break, 51),
    "droplet": (lambda s: 5.0, 51),
    "square_droplet": (lambda s: 2.0, 41),
    "open_channel": (lambda s: 2.0, 21),
    "cylinder_channel": (lambda s: 4.0, 41),
}


class UsageError(Exception):
    """A bad command-line argument (exit status 2)."""


class Interrupted(Exception):
    """Ctrl-C during a run (exit status 130); the message says where it stopped."""


def _factory(name):
    import jaxsph as js

    if name not in SCENES:
        raise UsageError(f"unknown scene {name!r}; scenes are: {', '.join(SCENES)}")
    return getattr(js.scenes, name)


def _parse_value(text):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    try:
        value = float(text)  # inf, -inf, nan
    except ValueError:
        return text
    return value if not math.isfinite(value) else text


def _build_scene(name, settings):
    import jaxsph as js

    factory = _factory(name)
    scene_args = {p for p in inspect.signature(factory).parameters if p != "model"}
    param_fields = {f.name for f in dataclasses.fields(js.Params)}
    model_fields = {f.name for f in dataclasses.fields(js.Model)}
    kwargs, params, model = {}, {}, {}
    targets = {"scene": (scene_args, kwargs), "params": (param_fields, params), "model": (model_fields, model)}
    for item in settings:
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        key, value = key.strip(), _parse_value(text.strip())
        prefix, _, bare = key.rpartition(".")
        if prefix:
            if prefix not in targets:
                raise UsageError(f"--set {key}: the prefix must be scene., params. or model., got {prefix!r}")
            fields, where = targets[prefix]
            if bare not in fields:
                raise UsageError(f"--set {key}: {bare!r} is not a {prefix} key; valid keys are {', '.join(sorted(fields))}")
        elif key in scene_args:
            bare, where = key, kwargs
        elif key in param_fields and key in model_fields:
            raise UsageError(f"--set {key}: both a Params leaf and a Model field; write params.{key}= or model.{key}=")
        elif key in param_fields:
            bare, where = key, params
        elif key in model_fields:
            bare, where = key, model
        else:
            valid = sorted(scene_args | param_fields | model_fields)
            raise UsageError(f"--set {key}: unknown key for scene {name!r}; valid keys are {', '.join(valid)}")
        if where is kwargs and bare == "dtype":
            value = {"float32": np.float32, "float64": np.float64}.get(value)
            if value is None:
                raise UsageError(f"--set dtype={text}: dtype must be float32 or float64")
        where[bare] = value
    if "scheme" in model and "scheme" in scene_args:
        kwargs.setdefault("scheme", model.pop("scheme"))  # the scene picks the scheme's own model
    if kwargs.get("dtype") is np.float64:
        import jax

        jax.config.update("jax_enable_x64", True)
    try:
        scene = factory(**kwargs)
        if model:
            scene = scene.replace(model=scene.model.replace(**model))
        if params:
            scene = scene.replace(params=scene.params.replace(**params))
            js.validate(scene)
    except (js.ConfigError, TypeError) as err:
        raise UsageError(str(err)) from None
    return scene


# The files a run writes into its folder (what --overwrite removes).
_RUN_FILES = ("trajectory.h5", "checkpoint.h5", "movie.mp4", "frame_*.png", ".tmp-*", "vtu")


def _run_files(out):
    return sorted(p for pattern in _RUN_FILES for p in glob.glob(os.path.join(out, pattern)))


def _prepare_out(out, args):
    """Check the output folder before the run: creatable, writable, not holding an earlier run
    unless --overwrite (its files are removed) or a checkpoint is resumed."""
    from jaxsph.errors import ConfigError
    from jaxsph.run.validate import ensure_folder

    if os.path.exists(out) and not os.path.isdir(out):
        raise UsageError(f"--out {out}: exists and is not a folder")
    try:
        ensure_folder(f"--out {out}", out, "the folder")
    except ConfigError as err:
        raise UsageError(str(err)) from None
    earlier = _run_files(out)
    resuming = args.checkpoint and os.path.exists(os.path.join(out, "checkpoint.h5"))
    if args.overwrite:
        for path in earlier:
            shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    elif earlier and not resuming:
        raise UsageError(f"--out {out}: holds an earlier run ({os.path.basename(earlier[0])}, ...); pass --overwrite "
                         "to replace it, or another --out")


def _check_field(field):
    from jaxsph.viz import FIELDS

    if field not in FIELDS:
        raise UsageError(f"--field {field}: unknown field; valid fields are {', '.join(FIELDS)}")


def _interrupted(out, checkpointed):
    """The one line printed after Ctrl-C."""
    path = os.path.join(out, "checkpoint.h5")
    if checkpointed and os.path.exists(path):
        try:
            import h5py

            with h5py.File(path, "r") as f:
                t = float(f["frames/t"][-1])
            where = f"the checkpoint holds t = {t:.4g} s"
        except (OSError, KeyError, IndexError):
            where = "the checkpoint is unreadable"
        return f"jaxsph: interrupted; {where}; run the same command again to resume"
    return "jaxsph: interrupted; nothing was kept (the trajectory is published only at the end); add --checkpoint to make a run resumable"


def _run(args):
    import jaxsph as js
    from jaxsph import io, viz
    from jaxsph.results import dt_words

    _check_field(args.field)
    if args.frames is not None and args.frames < 1:
        raise UsageError(f"--frames {args.frames}: must be an integer >= 1")
    scene = _build_scene(args.scene, args.set or [])
    t_default, frames_default = SCENES[args.scene]
    t_end = args.t_end if args.t_end is not None else t_default(scene)
    n_frames = args.frames if args.frames is not None else frames_default
    out = args.out or os.path.join("runs", args.scene)
    try:
        js.validate(scene, t_end, n_frames)
    except js.ConfigError as err:
        raise UsageError(str(err)) from None
    _prepare_out(out, args)
    start = time.perf_counter()
    failure = None
    try:
        res = js.simulate(scene, t_end=t_end, n_frames=n_frames, progress=not args.quiet,
                          output=os.path.join(out, "trajectory.h5"),
                          checkpoint=os.path.join(out, "checkpoint.h5") if args.checkpoint else None)
    except js.ConfigError as err:
        raise UsageError(str(err)) from None
    except js.SimulationError as err:
        failure, res = err, err.result
    except KeyboardInterrupt:
        raise Interrupted(_interrupted(out, args.checkpoint)) from None
    files = [os.path.join(out, "trajectory.h5")]
    if len(res.frames.t):
        if not args.no_files:
            files.append(io.write_vtu_series(os.path.join(out, "vtu"), res))
        if not args.no_render:
            files += viz.render_result(out, res, field=args.field)
            files.append(viz.animate(os.path.join(out, "movie.mp4"), res, field=args.field))
    wall = time.perf_counter() - start
    if failure is not None:
        print(f"{args.scene}: {failure}", file=sys.stderr)
    t_last = res.frames.t[-1] if len(res.frames.t) else 0.0
    steps = f"{res.steps} steps of dt = {dt_words(res.dt, res.dt_min, res.dt_max)}"
    retired = int(res.retired[-1]) if res.retired is not None and len(res.retired) else 0
    left = f" ({retired} retired: they left the domain)" if retired else ""
    through = ""
    if res.zone_mass is not None and res.zone_mass.size:
        per = " per metre" if scene.model.dim == 2 else ""
        through = "; mass through the zones' faces " + ", ".join(
            f"{zone.kind} {mass:.4g} kg{per}" for zone, mass in zip(scene.domain.zones, res.zone_mass[-1]))
    solver = ""
    if res.solver:
        solver = (f"; {res.solver['density_iterations_mean']:.1f} density-solve iterations a step (at most "
                  f"{res.solver['density_iterations_max']})")
    print(f"{args.scene}: {res.status.message}; {steps} to t = {t_last:.4g} s, "
          f"{scene.state.n} particles{left}{through}{solver}, {wall:.1f} s wall ({res.compile_time:.1f} s compiling); "
          f"files in {out}")
    return 0 if res.status.ok else 1


def _list(args):
    for name in SCENES:
        factory = _factory(name)
        sig = inspect.signature(factory)
        params = ", ".join(f"{p.name}={p.default!r}" for p in sig.parameters.values()
                           if p.default is not inspect.Parameter.empty and p.name not in ("model", "dtype"))
        doc = (factory.__doc__ or "").strip().splitlines()[0]
        print(f"{name}: {doc}\n    {params}")
    return 0


def _render(args):
    from jaxsph import io, viz

    _check_field(args.field)
    path = os.path.join(args.folder, "trajectory.h5")
    if not os.path.exists(path):
        raise UsageError(f"render: no trajectory.h5 in {args.folder!r}")
    try:
        res = io.load_result(path)
    except ValueError as err:  # ConfigError: not a readable trajectory
        raise UsageError(f"render: {err}") from None
    if not len(res.frames.t):
        raise UsageError(f"render: {path!r} holds no frame")
    paths = viz.render_result(args.folder, res, field=args.field)
    paths.append(viz.animate(os.path.join(args.folder, "movie.mp4"), res, field=args.field))
    print(f"rendered {len(paths)} files in {args.folder}")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one `UsageError` line (exit status 2)."""

    def error(self, message):
        raise UsageError(message)


def _parser():
    parser = _Parser(prog="jaxsph", description="weakly compressible SPH in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene and write its files")
    run.add_argument("scene", help="scene name (see 'jaxsph list')")
    run.add_argument("--t-end", type=float, help="end time in seconds (default: the scene's)")
    run.add_argument("--frames", type=int, help="number of frames (default: the scene's)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE", help="scene argument, Params leaf or Model field")
    run.add_argument("--out", help="output folder (default runs/SCENE)")
    run.add_argument("--field", default="speed", help="field to colour by: speed, pressure, density, vx, vy, vz")
    run.add_argument("--checkpoint", action="store_true", help="checkpoint every frame; rerun to resume")
    run.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out (its files are removed)")
    run.add_argument("--no-render", action="store_true", help="skip PNG snapshots and the movie")
    run.add_argument("--no-files", action="store_true", help="skip the VTU series")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    sub.add_parser("list", help="list the scenes and their parameters")
    render = sub.add_parser("render", help="render a run folder's trajectory.h5")
    render.add_argument("folder")
    render.add_argument("--field", default="speed")
    return parser


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(argv)
        handler = {"run": _run, "list": _list, "render": _render}[args.command]
        return handler(args)
    except UsageError as err:
        print(f"jaxsph: error: {err}", file=sys.stderr)
        return 2
    except Interrupted as err:
        print(str(err), file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("jaxsph: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""``kp-promp``: command-line interface of the core (no ROS needed).

Subcommands print JSON on stdout (machine-readable) and report bad input as one line
``kp-promp: error: ...`` on stderr with exit code 2.

``kp-promp bringup ...`` and ``kp-promp study ...`` are applications, not core commands: they
live in the layers above the core (the nodes in ``kp_promp.ros``, the sim in ``sim_bridge``),
which the core must not reach by any route, not even by a module name in a string
(``test/test_packaging.py`` checks the core's source and what importing it loads). So the
core does not know where they are. ``setup.py`` declares each application twice: as a
console script of its own (``kp-promp-bringup``, ``kp-promp-study``) and in the entry-point
group :data:`APPLICATION_GROUP`. ``kp-promp NAME ARGS...`` looks ``NAME`` up in that group of
the installed distributions (:func:`importlib.metadata.entry_points`) and returns what its
``main(ARGS)`` returns. The dependency points from the packaging to the applications, and
the core names only the group. An application is imported only when it is called
(``kp-promp --help`` lists the group without loading it), and a core command does not even
read the group. A core command of the same name wins over an application. From a source
tree that is not installed there are no entry points: the core commands work and the
applications are unknown commands (their own console scripts are not installed either).

Rejected: the ``kp-promp`` script as a dispatcher in the ROS layer (the core's commands,
which need no ROS, would belong to it, and it would have to name the sim's ``study``), and
module names kept in the core (the core would still depend on the layers above, and the
layering check would have to tell the strings that are module paths from the others).
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

__all__ = ["APPLICATION_GROUP", "applications", "build_parser", "demonstration_files", "main", "read_key_positions"]

#: Entry-point group of the applications ``kp-promp NAME ...`` runs, declared in setup.py:
#: ``NAME = module:main`` where ``main(argv)`` takes the arguments after ``NAME``.
APPLICATION_GROUP = "kp_promp.applications"


def applications() -> dict[str, EntryPoint]:
    """The installed applications by command name (nothing is imported)."""
    return {entry.name: entry for entry in entry_points(group=APPLICATION_GROUP)}


def _limits(text: str) -> float | list[float]:
    """``0.15`` or a per-axis list ``0.15,0.15,0.1``."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number or comma-separated numbers: {text!r}") from None
    return values[0] if len(values) == 1 else values


def read_key_positions(path: str | Path) -> np.ndarray:
    """Key positions (N, d) from JSON: a demonstration document, ``{"key_positions": [[...]]}``
    or a plain list of positions."""
    from kp_promp.demonstration import DEMONSTRATION_FORMAT, Demonstration
    from kp_promp.documents import read_json
    document = read_json(path)
    if isinstance(document, dict) and document.get("format") == DEMONSTRATION_FORMAT:
        return Demonstration.from_document(document, str(path)).key_positions
    positions = document.get("key_positions") if isinstance(document, dict) else document
    if not isinstance(positions, list):
        raise ValueError(f"{path}: expected a demonstration document, a list of positions or "
                         "an object with 'key_positions'")
    try:
        return np.array([p["position"] if isinstance(p, dict) else p for p in positions], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: key_positions must be lists of numbers of equal length") from None


def _timing_document(timing) -> dict:
    return {"durations": timing.durations.tolist(), "total_time": timing.total,
            "rest_knots": list(timing.rest_knots), "stops": list(timing.stops)}


def cmd_timing(args: argparse.Namespace) -> dict:
    from kp_promp.timing import common_timing, time_optimal_timing
    demos = [read_key_positions(f) for f in args.files]
    per_demo = [_timing_document(time_optimal_timing(y, args.v_max, args.a_max, dwell=args.dwell)) for y in demos]
    if len(demos) == 1:
        return per_demo[0]
    common = common_timing(demos, args.v_max, args.a_max, method=args.method, dwell=args.dwell)
    return {"demonstrations": [{"file": str(f), **doc} for f, doc in zip(args.files, per_demo)],
            "common": _timing_document(common)}


def cmd_plot_basis(args: argparse.Namespace) -> dict:
    from kp_promp.plotting import plot_basis, plot_timed_trajectory, save_figure
    from kp_promp.timing import time_optimal_timing
    written = []
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.demo is None:
        save_figure(plot_basis(args.durations), out)
        return {"written": [str(out)]}
    y = read_key_positions(args.demo)
    timing = time_optimal_timing(y, args.v_max, args.a_max)
    save_figure(plot_basis(timing.durations), out)
    trajectory = out.with_name(out.stem + "_trajectory" + out.suffix)
    save_figure(plot_timed_trajectory(y, timing.durations, args.v_max, args.a_max, timing.rest_knots),
                trajectory)
    written += [str(out), str(trajectory)]
    return {"written": written, **_timing_document(timing)}


def _pose(text: str):
    """``X,Y,Z,QX,QY,QZ,QW`` (or ``X,Y,Z`` for an identity orientation) as a Pose."""
    from kp_promp.transforms import Pose
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not comma-separated numbers: {text!r}") from None
    if len(values) not in (3, 7):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z or X,Y,Z,QX,QY,QZ,QW, got {len(values)} numbers")
    try:
        return Pose.create(values[:3], values[3:] or (0.0, 0.0, 0.0, 1.0), "pose")
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _frame(text: str):
    """``NAME=X,Y,Z,QX,QY,QZ,QW``."""
    name, sep, pose = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=X,Y,Z,QX,QY,QZ,QW, got {text!r}")
    return name, _pose(pose)


def _frame_poses(args: argparse.Namespace) -> dict:
    poses = dict(args.frame or [])
    if getattr(args, "drill_pose", None) is not None:
        poses["drill"] = args.drill_pose
    return poses


def _context(args: argparse.Namespace):
    return None if args.context is None else _limits(args.context)


def demonstration_files(arguments: Sequence[str]) -> list[Path]:
    """The files named, a folder standing for its ``*.json`` files (sorted); an empty folder is an error."""
    paths = []
    for argument in map(Path, arguments):
        if argument.is_dir():
            found = sorted(argument.glob("*.json"))
            if not found:
                raise ValueError(f"{argument}: a folder without demonstration files (*.json)")
            paths += found
        else:
            paths.append(argument)
    return paths


def cmd_learn(args: argparse.Namespace) -> dict:
    from kp_promp.demonstration import load_demonstrations
    from kp_promp.model import Regularization, learn
    demos = load_demonstrations(demonstration_files(args.demos))
    model = learn(demos, args.v_max, args.a_max, frames=args.frames, components=args.components,
                  regularization=Regularization(strength=args.regularization), timing_method=args.timing,
                  rest_at_gripper_actions=args.rest_at_gripper_actions)
    model.save(args.output)
    return {"model": str(args.output), "frames": list(model.frames), "components": model.n_components,
            "durations": model.timing.durations.tolist(), "total_time": model.timing.total,
            "rest_knots": [k + 1 for k in model.timing.rest_knots]}


def cmd_info(args: argparse.Namespace) -> None:
    from kp_promp.model import KPModel
    model = KPModel.load(args.model)
    lines = [f"{args.model}: kp_promp model, {model.n_key_positions} key positions, {len(model.sources)} "
             f"demonstrations", f"  limits: v_max {model.v_max.tolist()} m/s, a_max {model.a_max.tolist()} m/s^2",
             f"  timing: h = {np.round(model.timing.durations, 4).tolist()} s, T = {model.timing.total:.3f} s"
             + (f", rests at key positions {[k + 1 for k in model.timing.rest_knots]}"
                if model.timing.rest_knots else ""),
             f"  gripper: {' -> '.join(model.gripper)}", f"  frames: {', '.join(model.frames)}; context: "
             f"{model.context_dim} values; components: {model.n_components} "
             f"(weights {np.round(model.mixture_weights, 3).tolist()})"]
    for name in model.frames:
        for c, component in enumerate(model.components[name]):
            std = np.sqrt(np.diag(component.weights.covariance))[:3 * model.n_key_positions].reshape(-1, 3)
            spread = ", ".join(f"{1e3 * s.max():.1f}" for s in std)
            lines.append(f"  {name}[{c}]: key-position std (max axis, mm): {spread}")
    print("\n".join(lines))


def cmd_predict(args: argparse.Namespace) -> dict:
    from kp_promp.model import KPModel
    return KPModel.load(args.model).predict(_frame_poses(args), _context(args))


def cmd_plot(args: argparse.Namespace) -> dict:
    from kp_promp.model import KPModel
    from kp_promp.plotting import plot_model, save_figure
    model = KPModel.load(args.model)
    poses = model.frame_poses(_frame_poses(args))
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    save_figure(plot_model(model, {k: v for k, v in poses.items() if k != "base"}, _context(args)), args.output)
    return {"written": [str(args.output)]}


def _add_frames(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frame", type=_frame, action="append", metavar="NAME=X,Y,Z,QX,QY,QZ,QW",
                        help="current pose of a task frame in panda_link0 (repeatable)")
    parser.add_argument("--drill-pose", type=_pose, metavar="X,Y,Z,QX,QY,QZ,QW", help="same as --frame drill=...")
    parser.add_argument("--context", help="task context s, comma-separated")


def _add_limits(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument("--v-max", type=_limits, required=required, default=None if required else 0.15,
                        help="velocity limit, scalar or per axis (comma-separated)")
    parser.add_argument("--a-max", type=_limits, required=required, default=None if required else 2.0,
                        help="acceleration limit, scalar or per axis (comma-separated)")


def build_parser(installed: Mapping[str, EntryPoint] | None = None) -> argparse.ArgumentParser:
    """The core commands, and one entry per installed application for ``--help`` (:func:`main`
    runs an application before parsing, so its entry only names it)."""
    parser, sub = _core_parser()
    for name, entry in sorted((installed or {}).items()):
        sub.add_parser(name, help=f"application {entry.value} (kp-promp {name} --help)")
    return parser


def _core_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    parser = argparse.ArgumentParser(prog="kp-promp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    timing = sub.add_parser("timing", help="time-optimal durations of key positions (eq. 3)")
    timing.add_argument("files", nargs="+", help="JSON key positions (demonstration documents or lists)")
    _add_limits(timing)
    timing.add_argument("--dwell", type=float, default=0.2, help="duration of a stop at repeated key positions")
    timing.add_argument("--method", choices=("stretch", "joint"), default="stretch",
                        help="common timing of several files (default: paper's maximum, stretched)")
    timing.set_defaults(run=cmd_timing)

    plot = sub.add_parser("plot-basis", help="PNG of the basis functions (Fig. 3) and of a timed demo")
    plot.add_argument("--durations", type=float, nargs="+", default=[1.0, 1.5],
                      help="segment durations when no --demo is given")
    plot.add_argument("--demo", help="key positions file: plot its time-optimal basis and trajectory")
    _add_limits(plot, required=False)
    plot.add_argument("-o", "--output", default="basis.png")
    plot.set_defaults(run=cmd_plot_basis)

    learn = sub.add_parser("learn", help="learn a model from demonstration files (section III)")
    learn.add_argument("demos", nargs="+", help="demonstration JSON files, or folders of them")
    learn.add_argument("-o", "--output", required=True, help="model JSON to write")
    _add_limits(learn)
    learn.add_argument("--frames", nargs="*", default=None,
                       help="task frames besides the base (default: every frame all demonstrations carry)")
    learn.add_argument("--components", type=int, default=1, help="mixture components (eq. 4)")
    learn.add_argument("--regularization", type=float, default=1.0, help="covariance prior strength")
    learn.add_argument("--timing", choices=("stretch", "joint"), default="stretch", help="common timing method")
    learn.add_argument("--rest-at-gripper-actions", action=argparse.BooleanOptionalAction, default=True,
                       help="rest where the gripper acts (default) or pass through those key positions")
    learn.set_defaults(run=cmd_learn)

    info = sub.add_parser("info", help="human summary of a model")
    info.add_argument("model")
    info.set_defaults(run=cmd_info)

    predict = sub.add_parser("predict", help="key poses in panda_link0 for given frame poses (JSON)")
    predict.add_argument("model")
    _add_frames(predict)
    predict.set_defaults(run=cmd_predict)

    plot_model = sub.add_parser("plot", help="PNG of the trajectory distribution for given frame poses (Fig. 1)")
    plot_model.add_argument("model")
    _add_frames(plot_model)
    plot_model.add_argument("-o", "--output", default="model.png")
    plot_model.set_defaults(run=cmd_plot)
    return parser, sub


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, commands = _core_parser()
    if not argv or argv[0] not in commands.choices:  # an application, --help or a mistake
        installed = applications()
        if argv and argv[0] in installed:
            return installed[argv[0]].load()(argv[1:])
        parser = build_parser(installed)
    args = parser.parse_args(argv)
    run: Callable[[argparse.Namespace], dict | None] = args.run
    try:
        result = run(args)
    except ValueError as error:
        print(f"kp-promp: error: {error}", file=sys.stderr)
        return 2
    if result is not None:
        try:
            json.dump(result, sys.stdout, indent=2)
            sys.stdout.write("\n")
            sys.stdout.flush()
        except BrokenPipeError:  # e.g. piped into head: not an error of ours
            sys.stdout = None
    return 0


if __name__ == "__main__":
    sys.exit(main())

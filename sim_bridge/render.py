"""Offscreen rendering of the scene to PNG frames and GIFs (pillow).

Rendering is optional: without an OpenGL backend (a display, or OSMesa/EGL offscreen)
:func:`rendering_available` says why and :class:`SceneRenderer` raises
:class:`RenderingUnavailable` with that reason; nothing else in ``sim_bridge`` needs it.
MuJoCo chooses its backend when first imported: ``import sim_bridge`` sets
``MUJOCO_GL=osmesa`` when there is no display, unless ``MUJOCO_GL`` is set already.

Command line (writes the pictures of the README)::

    python -m sim_bridge.render scene  --out docs/scene.png
    python -m sim_bridge.render pusher --out docs/pusher.gif
    python -m sim_bridge.render peg    --out docs/peg_in_hole.gif
    python -m sim_bridge.render plate  --out docs/plate_pushing.gif
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Iterable

import mujoco
from numpy.typing import NDArray
from PIL import Image

from kp_promp.transforms import Pose, interpolate
from sim_bridge.control import JointImpedanceIK
from sim_bridge.scenarios import GRASP_IN_DRILL, PREGRASP_IN_DRILL, PUSHER_PARK
from sim_bridge.sim import PandaScene
from sim_bridge.tasks import scene_class

__all__ = ["VIEWS", "FrameRecorder", "RenderingUnavailable", "SceneRenderer", "View", "render_as_it_runs",
           "render_replay", "rendering_available", "save_gif", "save_png", "save_png_frames"]


class RenderingUnavailable(RuntimeError):
    """No OpenGL backend to render with (the message says which and why)."""


@dataclass(frozen=True)
class View:
    """A free camera: the point looked at (3,), distance (m), azimuth and elevation (degrees)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float


VIEWS: dict[str, View] = {"overview": View((0.35, 0.0, 0.15), 2.0, 150.0, -28.0),
                          "workspace": View((0.42, -0.12, 0.25), 1.75, 135.0, -22.0),
                          "peg_in_hole": View((0.42, -0.14, 0.26), 1.45, 122.0, -20.0),
                          "plate_pushing": View((0.45, -0.05, 0.2), 1.5, 120.0, -30.0)}


@lru_cache(maxsize=1)
def rendering_available() -> tuple[bool, str]:
    """Whether offscreen rendering works here, and if not, why (checked once per process)."""
    try:
        renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8)
    except Exception as error:  # backends fail with ImportError, RuntimeError or mujoco.FatalError
        backend = os.environ.get("MUJOCO_GL", "glfw (default)")
        return False, (f"no OpenGL backend for offscreen rendering (MUJOCO_GL={backend}): {error}. Install "
                       "libosmesa6 and set MUJOCO_GL=osmesa before importing mujoco, or run with a display")
    renderer.close()
    return True, "ok"


class SceneRenderer:
    """Renders a :class:`PandaScene` from a view or the wrist camera; use as a context manager.

    Frames are RGB arrays (height, width, 3) of uint8.
    """

    def __init__(self, scene: PandaScene, width: int = 640, height: int = 480, view: str | View = "overview"):
        available, reason = rendering_available()
        if not available:
            raise RenderingUnavailable(reason)
        self.scene = scene
        self._renderer = mujoco.Renderer(scene.model, height, width)
        self._camera = mujoco.MjvCamera()
        self.set_view(view)

    def set_view(self, view: str | View) -> None:
        """Look from one of :data:`VIEWS`, a :class:`View`, or ``"wrist_camera"``."""
        if view == "wrist_camera":
            self._camera = "wrist_camera"
            return
        if isinstance(view, str):
            if view not in VIEWS:
                raise ValueError(f"view: expected one of {sorted(VIEWS)} or 'wrist_camera', got {view!r}")
            view = VIEWS[view]
        camera = mujoco.MjvCamera()
        camera.lookat[:], camera.distance = view.lookat, view.distance
        camera.azimuth, camera.elevation = view.azimuth, view.elevation
        self._camera = camera

    def render(self) -> NDArray:
        self._renderer.update_scene(self.scene.data, camera=self._camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def save_png(frame: NDArray, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).save(path, optimize=True)
    return path


def save_png_frames(frames: Iterable[NDArray], directory: str | Path, prefix: str = "frame") -> list[Path]:
    """Each frame as ``<directory>/<prefix>_0000.png``, ``_0001.png``, ..."""
    return [save_png(frame, Path(directory) / f"{prefix}_{index:04d}.png") for index, frame in enumerate(frames)]


class FrameRecorder:
    """Collects a frame every ``1 / fps`` s of sim time; call :meth:`capture` after each step."""

    def __init__(self, renderer: SceneRenderer, fps: float = 10.0):
        if not fps > 0:
            raise ValueError(f"fps: must be positive, got {fps}")
        self.renderer, self.period = renderer, 1.0 / fps
        self.frames: list[NDArray] = []
        self._next = renderer.scene.time

    def capture(self) -> None:
        if self.renderer.scene.time + 1e-9 >= self._next:
            self.frames.append(self.renderer.render())
            self._next += self.period


def save_gif(frames: Iterable[NDArray], path: str | Path, fps: float = 10.0, colors: int = 192) -> Path:
    """An endlessly looping GIF of ``frames``; one shared palette keeps it small."""
    images = [Image.fromarray(frame) for frame in frames]
    if not images:
        raise ValueError("save_gif: no frames")
    palette = images[len(images) // 2].quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    quantized = [image.quantize(palette=palette, dither=Image.Dither.NONE) for image in images]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    quantized[0].save(path, save_all=True, append_images=quantized[1:], duration=int(round(1000 / fps)), loop=0,
                      optimize=True)
    return path


def render_replay(scenario: str, samples: Iterable[tuple[float, NDArray, Pose]], path: str | Path,
                  fps: float = 8.0, width: int = 480, height: int = 320, view: str | View = "workspace") -> Path:
    """A GIF of a recorded run: samples ``(t, joint positions (9,), drill pose)`` in time order.

    The scene is posed kinematically (:meth:`PandaScene.show`), one frame every ``1/fps`` s.
    """
    scene = PandaScene(scenario)
    frames, next_time = [], None
    with SceneRenderer(scene, width, height, view) as renderer:
        for t, positions, drill in samples:
            if next_time is None or t >= next_time:
                scene.show(positions, drill, PUSHER_PARK if scene.scenario.push is None else None)
                frames.append(renderer.render())
                next_time = t + 1.0 / fps
    return save_gif(frames, path, fps)


def render_scene(path: Path, scenario: str = "handover", width: int = 960, height: int = 640) -> Path:
    """A still of the scene at the start of ``scenario`` (of any task)."""
    scene = scene_class(scenario)(scenario)
    with SceneRenderer(scene, width, height, "overview") as renderer:
        return save_png(renderer.render(), path)


def render_pusher(path: Path, width: int = 480, height: int = 320, fps: float = 10.0) -> Path:
    """The handover: the pusher pushes the drill twice while the arm hovers over it, then it grasps and lifts."""
    scene = PandaScene("handover")
    controller = JointImpedanceIK(scene.state().position[:7], scene.control_period)
    start = scene.tcp_pose()
    with SceneRenderer(scene, width, height, "workspace") as renderer:
        recorder = FrameRecorder(renderer, fps)

        def run(seconds: float, target) -> None:
            for _ in range(int(round(seconds / scene.control_period))):
                state = scene.state()
                scene.step(controller.torque(state.position[:7], state.velocity[:7], target(scene.time)))
                recorder.capture()

        # follow the moving drill from above (its true pose), until the pusher has backed off
        run(5.0, lambda t: interpolate(start, scene.drill_pose() * PREGRASP_IN_DRILL, min(t / 2.5, 1.0)))
        drill = scene.drill_pose()
        above, grasp = drill * PREGRASP_IN_DRILL, drill * GRASP_IN_DRILL
        run(1.0, lambda t: interpolate(above, grasp, min((t - 5.0) / 0.8, 1.0)))
        scene.gripper(True)
        run(0.6, lambda t: grasp)
        run(1.2, lambda t: interpolate(grasp, above, min((t - 6.6) / 1.0, 1.0)))
    return save_gif(recorder.frames, path, fps)


def render_as_it_runs(run: Callable[[Callable[[PandaScene], None]], object], path: Path, width: int = 480,
                      height: int = 320, fps: float = 10.0, camera: str | View = "workspace") -> Path:
    """A GIF of ``run(observe)``, which calls ``observe(scene)`` as the scene steps.

    The renderer is made for the first scene ``observe`` is called with and renders that one: a
    run of several scenes (trials) is rendered by passing ``observe`` to the first one only.
    """
    recorder = None
    with contextlib.ExitStack() as stack:
        def capture(scene: PandaScene) -> None:
            nonlocal recorder
            if recorder is None:
                recorder = FrameRecorder(stack.enter_context(SceneRenderer(scene, width, height, camera)), fps)
            recorder.capture()

        run(capture)
    if recorder is None:
        raise ValueError("render_as_it_runs: the run observed no step")
    return save_gif(recorder.frames, path, fps)


def render_peg(path: Path, width: int = 480, height: int = 320, fps: float = 10.0) -> Path:
    """The first shoved peg-in-hole trial of the README's table (``pegtest1``, seed 0), rendered as it runs."""
    from sim_bridge.peg_trials import learn_peg_model, run_trial  # the learned skill: only for this picture
    return render_as_it_runs(lambda observe: run_trial(learn_peg_model(), "pegtest1", 0, observe=observe),
                             path, width, height, fps, "peg_in_hole")


def render_plate(path: Path, width: int = 400, height: int = 270, fps: float = 5.0) -> Path:
    """A plate-pushing session of the README (seed 0: a drag, then a nudge mid-push), rendered as it runs."""
    from sim_bridge.plate_trials import learn_plate_model, run_session  # the learned skill: only for this picture
    return render_as_it_runs(lambda observe: run_session(learn_plate_model(), seed=0, disturbances=2,
                                                         observe=observe),
                             path, width, height, fps, "plate_pushing")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.render", description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("scene", "pusher", "peg", "plate"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    available, reason = rendering_available()
    if not available:
        print(f"sim_bridge.render: {reason}", file=sys.stderr)
        return 3
    path = {"scene": render_scene, "pusher": render_pusher, "peg": render_peg, "plate": render_plate}[args.what](
        args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

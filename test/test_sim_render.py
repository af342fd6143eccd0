"""Offscreen rendering of the scene (skipped, with the reason, where no backend exists)."""

import numpy as np
import pytest
from PIL import Image

from sim_bridge.render import FrameRecorder, SceneRenderer, rendering_available, save_gif, save_png_frames
from sim_bridge.sim import PandaScene

available, reason = rendering_available()
pytestmark = pytest.mark.skipif(not available, reason=reason)


def test_a_run_renders_to_png_frames_and_a_gif(tmp_path):
    scene = PandaScene("handover")
    with SceneRenderer(scene, width=96, height=64, view="workspace") as renderer:
        recorder = FrameRecorder(renderer, fps=20.0)
        for _ in range(300):  # 0.3 s: frames at 0, 0.05, ..., 0.3 s
            scene.step()
            recorder.capture()
        wrist = (renderer.set_view("wrist_camera"), renderer.render())[1]
    frames = recorder.frames
    assert len(frames) == 7 and frames[0].shape == (64, 96, 3) and frames[0].dtype == np.uint8
    assert frames[0].std() > 10, "a blank picture"
    assert wrist.std() > 5 and not np.array_equal(wrist, frames[-1])
    paths = save_png_frames(frames, tmp_path / "frames")
    assert [p.name for p in paths[:2]] == ["frame_0000.png", "frame_0001.png"]
    gif = save_gif(frames, tmp_path / "run.gif", fps=20.0)
    with Image.open(gif) as image:  # pillow merges identical consecutive frames, adding their durations
        durations = []
        for index in range(image.n_frames):
            image.seek(index)
            durations.append(image.info["duration"])
        assert image.size == (96, 64) and sum(durations) == len(frames) * 50


def test_unknown_view_is_refused():
    with SceneRenderer(PandaScene(), width=32, height=24) as renderer:
        with pytest.raises(ValueError, match="view"):
            renderer.set_view("ceiling")

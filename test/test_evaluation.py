"""Scoring and effort (section V-B, eq. 11) on hand-made runs with known answers."""

import numpy as np
import pytest

from kp_promp.evaluation import acceleration_effort, score_pick_and_place, tracking_error


def test_effort_of_a_cubic_matches_the_hand_computation():
    t = np.linspace(0.0, 1.0, 1001)
    y = np.stack([t**3, 2 * t**3, np.zeros_like(t)], axis=1)  # yddot = (6t, 12t, 0)
    expected = 180.0 * (1.0 / 3.0)  # int (36 + 144) t^2 dt
    assert acceleration_effort(t, y) == pytest.approx(expected, rel=5e-3)


def test_effort_of_a_sine_and_resampling():
    t = np.sort(np.random.default_rng(0).uniform(0, 2 * np.pi, 5000))
    t[0], t[-1] = 0.0, 2 * np.pi
    y = np.sin(t)[:, None]  # yddot = -sin t, int sin^2 over a period = pi
    assert acceleration_effort(t, y, period=1e-3) == pytest.approx(np.pi, rel=1e-3)
    with pytest.raises(ValueError, match="uniform sampling"):
        acceleration_effort(t, y)


def run(dropped_at=None, box="T1"):
    t = np.arange(0.0, 20.0, 0.05)
    held = (t >= 5.3) & (t <= 15.0)
    if dropped_at is not None:
        held &= t < dropped_at
    z = np.where(held, 0.15, 0.0)
    landed = [box if time > 15.3 else None for time in t]
    return t, held, landed, z


def test_score_of_a_good_run():
    score = score_pick_and_place(*run(), grasp_time=5.0, release_time=15.0)
    assert (score.grasp, score.place, score.points) == (True, True, 2)


def test_score_detects_a_dropped_drill_and_a_missed_box():
    dropped = score_pick_and_place(*run(dropped_at=9.0), grasp_time=5.0, release_time=15.0)
    assert not dropped.grasp and dropped.reason == "dropped or not lifted"
    missed = score_pick_and_place(*run(box=None), grasp_time=5.0, release_time=15.0)
    assert missed.grasp and not missed.place and missed.points == 1
    never = score_pick_and_place(*run(), grasp_time=None, release_time=None)
    assert never.points == 0


def test_tracking_error():
    positions = np.zeros((4, 3))
    references = np.array([[0, 0, 0], [0.003, 0, 0], [0, 0.004, 0], [0, 0, 0]])
    maximum, rms = tracking_error(positions, references)
    assert maximum == pytest.approx(0.004) and rms == pytest.approx(np.sqrt((9e-6 + 16e-6) / 4))

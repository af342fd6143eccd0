#!/usr/bin/env python3
"""Regenerate the committed bags of ``bags/`` (run with the project's venv).

Runs the end-to-end demo (``kp_promp.ros.demo``) with two demonstrations (both into box T1,
one mixture component) and the handover,
then keeps: ``bags/teaching.mcap`` (the teaching session), ``bags/teaching/demo_*.json``
(what the recorder wrote), ``bags/model.json`` (what the learner published) and
``bags/handover.mcap`` (the controller's run). ``test/test_bag_replay.py`` replays them.

To stay small the bags are trimmed (their messages otherwise unchanged): the teaching
session keeps its joint states at 50 Hz plus each one a recorder call used (named by its
stamp in the event), and neither bag keeps ``/clock`` or the hand's wrenches; the
control run keeps its first 8 s, the part the replay test runs, at the full 1 kHz.

A recorder on a heavily loaded machine can lose messages (seen at a load average of 6-17 on 2
cores: joint states the teaching used, gaps of 20 ms in the control run): such a session is
refused (RuntimeError) rather than committed, as the replay test could not replay it.

    .venv/bin/python tools/make_bags.py
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DROPPED = ("/clock", "/sim/hand_wrench")
TEACHING_PERIOD_NS = 20_000_000  # 50 Hz
CONTROL_SECONDS = 8.0


def trim(source: Path, target: Path, keep) -> None:
    """Copy the messages of ``source`` for which ``keep(raw)`` holds, bytes unchanged."""
    from kp_promp.ros.bag import BagWriter, bag_summary, read_raw
    summary = bag_summary(source)
    with BagWriter(target) as writer:
        for name, info in summary.topics.items():
            if name not in DROPPED:
                writer.add_topic(name, info.type_name, info.qos_profiles(), info.type_hash or None)
        for raw in read_raw(source):
            if raw.topic not in DROPPED and keep(raw):
                writer.write(raw.topic, raw.data, raw.log_time, raw.publish_time)


def teaching_filter(source: Path):
    """Joint states at 50 Hz and every one a recorder call used; all else."""
    from kp_promp.ros.bag import read_messages
    used = {json.loads(m.data).get("joint_state_stamp") for _, m, _ in read_messages(source, ["/kp_recorder/events"])}
    # (drill poses are all kept: 30 Hz)
    stamps = {log: m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
              for _, m, log in read_messages(source, ["/joint_states"])}
    missing = sorted(used - set(stamps.values()) - {None})
    if missing:  # the replay test could not find them: a bag recorded on a loaded machine lost messages
        raise RuntimeError(f"{source}: the recorder lost {len(missing)} joint states the teaching used "
                           f"(stamps {missing[:5]}...): record again on a less loaded machine")
    return lambda raw: (raw.topic != "/joint_states" or stamps[raw.log_time] in used
                        or raw.log_time % TEACHING_PERIOD_NS < 1e6)


def control_filter(source: Path):
    """The run's first CONTROL_SECONDS of sim time: everything logged before the first joint
    state stamped later than that after the run's start (its ``started`` event: the sim's reset,
    whose clock runs on); commands have no stamp, but follow their state."""
    from kp_promp.ros.bag import read_messages
    from kp_promp.ros.demo import run_events
    start = run_events([json.loads(m.data) for _, m, _ in read_messages(source, ["/kp_controller/events"])])[0]["stamp"]
    end, stamps = None, []
    for _, message, log in read_messages(source, ["/joint_states"]):
        stamps.append(message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec)
        if stamps[-1] > start + CONTROL_SECONDS:
            end = log
            break
    gaps = np.diff([s for s in stamps if s >= start])
    if gaps.size and gaps.max() > 1.5 * np.median(gaps):  # the sim steps at a fixed period: a gap is a loss
        raise RuntimeError(f"{source}: the recorder lost joint states of the control run (a gap of "
                           f"{gaps.max() * 1e3:.1f} ms): record again on a less loaded machine")
    return lambda raw: end is None or raw.log_time < end


def main() -> int:
    from kp_promp.ros.demo import run_demo
    bags = ROOT / "bags"
    with tempfile.TemporaryDirectory() as work:
        out = Path(work) / "demo"
        run_demo(out, teach_scenarios=("demo1", "demo3"), runs=("handover",), render=False, components=1)
        # checked before anything in bags/ is replaced: a refused session leaves the committed bags as they are
        filters = {name: make_filter(out / "bags" / f"{name}.mcap")
                   for name, make_filter in (("teaching", teaching_filter), ("handover", control_filter))}
        if (bags / "teaching").exists():
            shutil.rmtree(bags / "teaching")
        (bags / "teaching").mkdir(parents=True)
        for demo in sorted((out / "demos").glob("demo_*.json")):
            shutil.copy(demo, bags / "teaching" / demo.name)
        model = json.loads((out / "model.json").read_text())
        model["demonstrations"] = [f"teaching/{Path(p).name}" for p in model["demonstrations"]]
        (bags / "model.json").write_text(json.dumps(model) + "\n")
        for name, keep in filters.items():
            source, target = out / "bags" / f"{name}.mcap", bags / f"{name}.mcap"
            target.unlink(missing_ok=True)
            trim(source, target, keep)
    for path in sorted(bags.rglob("*")):
        if path.is_file():
            print(f"{path.relative_to(ROOT)}: {path.stat().st_size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())

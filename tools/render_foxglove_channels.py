#!/usr/bin/env python3
"""A picture of what Foxglove's 3D panel draws from a bag's derived channels (no Foxglove needed).

Derives the channels of :mod:`kp_promp.ros.visualization` from a recorded bag exactly as
``mcap_recorder`` does while recording (with the model of ``--model`` as if it had been latched on
``/kp_learner/model`` at the start, and the arm's links as the boxes of ``robot_meshes:=box``),
decodes them with mcap_ros2's decoder and draws, at ``--time`` seconds into the bag: the links of
the arm as ``robot_description``'s boxes placed by ``/tf`` and ``/tf_static``, the markers of the
scene ``--scene`` (``drill``, ``peg_in_hole``, ``plate_pushing``: boxes, cylinders as 24-sided
prisms, spheres; each in its tf frame), and the model's key positions, mean path and 2-sigma tube
(for a model with a context, at the context its objects' poses give). A matplotlib rendering
of the same messages, not a Foxglove screenshot.

    .venv/bin/python tools/render_foxglove_channels.py bags/handover.mcap --model bags/model.json \\
        --time 6 -o docs/foxglove/handover.png
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np

FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


class _Sink:
    """The derived messages in memory: topic -> [(log time, CDR bytes)], and each topic's type."""

    def __init__(self):
        self.types, self.messages = {}, {}

    def has(self, topic):
        return topic in self.types

    def add(self, topic, type_name, qos):
        self.types[topic] = type_name
        self.messages[topic] = []

    def write(self, topic, data, log_time):
        self.messages[topic].append((log_time, data))


def derive(bag: Path, model: Path, scene: str = "drill") -> tuple[dict, int]:
    """Decoded derived messages (topic -> [(log time, message)]) and the bag's first log time."""
    from mcap_ros2._dynamic import generate_dynamic
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from kp_promp.ros.bag import checked_definition, read_raw
    from kp_promp.ros.visualization import DerivedChannels
    sink = _Sink()
    derived = DerivedChannels(sink, meshes="box", scene=scene)
    first = None
    for message in read_raw(bag):
        if first is None:
            first = message.log_time
            derived.on_message("/kp_learner/model", serialize_message(String(data=model.read_text())), first)
        derived.on_message(message.topic, message.data, message.log_time)
    decoded = {}
    for topic, type_name in sink.types.items():
        decode = generate_dynamic(type_name, checked_definition(type_name).text)[type_name]
        decoded[topic] = [(t, decode(data)) for t, data in sink.messages[topic]]
    return decoded, first


def _matrix(q) -> np.ndarray:
    from kp_promp import quaternion as quat
    return quat.to_matrix([q.x, q.y, q.z, q.w])


def world_poses(messages: dict, at: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every tf frame's pose in ``panda_link0`` from the last transform of each child up to log time ``at``."""
    latest = {}
    for topic in ("/tf_static", "/tf"):
        for log_time, message in messages[topic]:
            if log_time <= at:
                latest.update({t.child_frame_id: t for t in message.transforms})
    poses = {"panda_link0": (np.zeros(3), np.eye(3))}

    def pose(frame):
        if frame not in poses:
            transform = latest[frame]
            position, rotation = pose(transform.header.frame_id)
            t = transform.transform.translation
            poses[frame] = (position + rotation @ np.array([t.x, t.y, t.z]),
                            rotation @ _matrix(transform.transform.rotation))
        return poses[frame]

    for frame in latest:
        pose(frame)
    return poses


def _box(axes, center, size, rotation, color, alpha=1.0) -> None:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * np.asarray(size) / 2
    corners = corners @ rotation.T + center
    _polygons(axes, [corners[list(face)] for face in FACES], color, alpha)


def _polygons(axes, faces, color, alpha) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    axes.add_collection3d(Poly3DCollection(faces, facecolor=color, alpha=alpha, edgecolor=(0, 0, 0, 0.15),
                                           linewidth=0.3))


def _cylinder(axes, center, size, rotation, color, alpha=1.0, sides=24) -> None:
    """A cylinder marker (diameters ``size[:2]``, height ``size[2]`` along its z) as a prism."""
    theta = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    ring = np.stack([np.cos(theta) * size[0] / 2, np.sin(theta) * size[1] / 2, np.zeros(sides)], axis=1)
    bottom, top = (ring + [0.0, 0.0, dz] for dz in (-size[2] / 2, size[2] / 2))
    bottom, top = bottom @ rotation.T + center, top @ rotation.T + center
    sides_faces = [[bottom[k], bottom[(k + 1) % sides], top[(k + 1) % sides], top[k]] for k in range(sides)]
    _polygons(axes, [bottom, top, *sides_faces], color, alpha)


def _sphere(axes, center, size, color, alpha=1.0) -> None:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 12), np.linspace(0, np.pi, 7))
    radius = size[0] / 2
    axes.plot_surface(center[0] + radius * np.cos(u) * np.sin(v), center[1] + radius * np.sin(u) * np.sin(v),
                      center[2] + radius * np.cos(v), color=color, alpha=alpha, linewidth=0)


def _origin(element) -> tuple[np.ndarray, np.ndarray]:
    from kp_promp.ros.visualization import _rpy_matrix
    origin = element.find("origin")
    xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
    rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
    return np.array(xyz), _rpy_matrix(rpy)


def draw(messages: dict, at: int, path: Path, title: str) -> None:
    from kp_promp.plotting import pyplot, save_figure
    plt = pyplot()
    poses = world_poses(messages, at)
    figure = plt.figure(figsize=(8, 7))
    axes = figure.add_subplot(projection="3d")
    description = ElementTree.fromstring([m for t, m in messages["/robot_description"] if t <= at][-1].data)
    for link in description.findall("link"):
        for visual in link.findall("visual"):
            box = visual.find("geometry/box")
            if box is None or link.get("name") not in poses:
                continue
            position, rotation = poses[link.get("name")]
            offset, turn = _origin(visual)
            _box(axes, position + rotation @ offset, [float(v) for v in box.get("size").split()], rotation @ turn,
                 (0.78, 0.80, 0.85))
    from kp_promp.ros.visualization import CYLINDER, SPHERE
    (_, scene), *_ = messages["/kp_viz/scene"]
    for marker in scene.markers[1:]:
        frame_position, frame_rotation = poses.get(marker.header.frame_id, (np.zeros(3), np.eye(3)))
        p = marker.pose.position
        center = frame_position + frame_rotation @ np.array([p.x, p.y, p.z])
        color = (marker.color.r, marker.color.g, marker.color.b)
        size = [marker.scale.x, marker.scale.y, marker.scale.z]
        rotation = frame_rotation @ _matrix(marker.pose.orientation)
        alpha = 0.15 if marker.ns == "table" else 0.9 * marker.color.a
        if marker.type == CYLINDER:
            _cylinder(axes, center, size, rotation, color, alpha)
        elif marker.type == SPHERE:
            _sphere(axes, center, size, color, alpha)
        else:
            _box(axes, center, size, rotation, color, alpha)
    models = [m for t, m in messages.get("/kp_viz/model", []) if t <= at]
    for marker in models[-1].markers[1:] if models else []:
        points = np.array([[q.x, q.y, q.z] for q in marker.points]).reshape(-1, 3)
        color = (marker.color.r, marker.color.g, marker.color.b)
        if marker.ns == "mean_path":
            axes.plot(*points.T, color=color, linewidth=2, label="mean path")
        elif marker.ns == "tube_2sigma":
            from mpl_toolkits.mplot3d.art3d import Poly3DCollection
            axes.add_collection3d(Poly3DCollection(points.reshape(-1, 3, 3), facecolor=color, alpha=0.12,
                                                   edgecolor="none"))
        elif marker.ns == "key_positions":
            p = marker.pose.position
            axes.scatter([p.x], [p.y], [p.z], color=color, s=40, depthshade=False)
            axes.text(p.x, p.y, p.z + 0.04, str(marker.id + 1), fontsize=9)
    axes.set(xlim=(-0.2, 0.9), ylim=(-0.6, 0.6), zlim=(-0.05, 1.0), xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
    axes.set_box_aspect((1.1, 1.2, 1.05))
    axes.view_init(elev=18, azim=-62)
    axes.set_title(title, fontsize=10)
    save_figure(figure, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path)
    parser.add_argument("--model", type=Path, required=True, help="the model document shown (as if latched)")
    parser.add_argument("--time", type=float, default=6.0, help="seconds of log time into the bag")
    parser.add_argument("--scene", default="drill", choices=("drill", "peg_in_hole", "plate_pushing"),
                        help="the objects drawn (the recorder's scene parameter)")
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args(argv)
    messages, first = derive(args.bag, args.model, args.scene)
    draw(messages, first + int(args.time * 1e9), args.output,
         f"{args.bag.name} at {args.time:g} s: /tf, /robot_description (boxes), /kp_viz/scene, /kp_viz/model")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

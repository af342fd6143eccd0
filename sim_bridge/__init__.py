"""MuJoCo simulation of the Panda, the drill, the boxes and the pusher, as a ROS 2 node.

:class:`sim_bridge.sim.PandaScene` is the physics without ROS, :mod:`sim_bridge.node` the
``sim_bridge`` node, :mod:`sim_bridge.teacher` the scripted kinesthetic teacher, and
:mod:`sim_bridge.scenarios` the scene's constants (drill frame, grasp, boxes, presets).
Other tasks add a module each: :mod:`sim_bridge.peg_in_hole` (scene, presets, teaching) with
:mod:`sim_bridge.peg_trials` (shoved reproductions); :mod:`sim_bridge.tasks` maps a scenario
name to its task's scene and teaching script (what the ``sim_teacher`` node,
:mod:`sim_bridge.teacher_node`, shows in it).
"""

import os

# MuJoCo picks its OpenGL backend once, when first imported: without a display, render
# offscreen with OSMesa (set MUJOCO_GL yourself to choose another backend).
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "osmesa")

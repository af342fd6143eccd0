"""ament_python build of kp_promp: the core, the nodes and the MuJoCo bridge."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "kp_promp"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["kp_promp", "kp_promp.*", "sim_bridge", "sim_bridge.*",
                                    "msg_schemas"]),
    package_data={"msg_schemas": ["*.json", "*.msg"], "kp_promp": ["data/*/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/foxglove", ["docs/foxglove/kp_promp.json"]),  # the Foxglove layout
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="kp_promp developers",
    maintainer_email="kp-promp@example.org",
    description="Learning adaptive movement primitives from key-position demonstrations "
                "(optimal basis functions, probabilistic adaptive control) for the Franka Panda.",
    license="BSD-3-Clause",
    python_requires=">=3.11",
    entry_points={
        "console_scripts": [
            "kp-promp = kp_promp.cli:main",
            "kp_recorder = kp_promp.ros.recorder:main",
            "kp_learner = kp_promp.ros.learner:main",
            "kp_controller = kp_promp.ros.controller:main",
            "mcap_recorder = kp_promp.ros.mcap_recorder:main",
            "mcap_player = kp_promp.ros.mcap_player:main",
            "kp_viewer = kp_promp.ros.viewer:main",
            "sim_bridge = sim_bridge.node:main",
            "sim_teacher = sim_bridge.teacher:main",
            "kp-promp-bringup = kp_promp.ros.bringup:main",
            "kp-promp-study = sim_bridge.study:main",
            "kp-promp-teach = kp_promp.ros.teach:main",
        ],
        # `kp-promp NAME ...` runs NAME's main(argv) from this group (kp_promp/cli.py): the core
        # names no module of the nodes or the sim. Each one is also a console script above.
        "kp_promp.applications": [
            "bringup = kp_promp.ros.bringup:main",
            "study = sim_bridge.study:main",
            "teach = kp_promp.ros.teach:main",
        ],
    },
)

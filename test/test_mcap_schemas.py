"""ros2msg definitions and QoS metadata exactly as rosbag2 writes them; msg_schemas kept in sync."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import yaml
from mcap_ros2._dynamic import generate_dynamic
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

import msg_schemas
from kp_promp.ros import bag

REPO = Path(__file__).resolve().parents[1]
SHARE = Path(sys.prefix) / "share"  # where the ROS wheels install the interface files
DELIMITER = "=" * 80 + "\n"
INFINITE = Duration(nanoseconds=2**63 - 1)


def _generator():
    spec = importlib.util.spec_from_file_location("gen_msg_schemas", REPO / "tools" / "gen_msg_schemas.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _msg(type_name: str) -> str:
    package, name = type_name.split("/")
    return (SHARE / package / "msg" / f"{name}.msg").read_text(encoding="utf-8")


def test_committed_schemas_are_the_definitions_of_the_installed_files():
    generator = _generator()
    assert generator.main(["--check"]) == 0, "msg_schemas is stale: run tools/gen_msg_schemas.py"
    for type_name in generator.TYPES:
        assert msg_schemas.ros2msg_schema(type_name) == bag.message_definition(type_name).text


def test_pose_stamped_definition_is_rosbag2_full_text():
    # rosbag2: the root .msg, then each dependency once, depth first, a type's dependencies sorted
    expected = _msg("geometry_msgs/PoseStamped")
    for dependency in ("geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion",
                       "std_msgs/Header", "builtin_interfaces/Time"):
        expected += "\n" + DELIMITER + f"MSG: {dependency}\n" + _msg(dependency)
    assert bag.message_definition("geometry_msgs/msg/PoseStamped") == ("ros2msg", expected)
    assert msg_schemas.ros2msg_schema("geometry_msgs/msg/PoseStamped") == expected


def test_a_shared_dependency_appears_once_where_first_reached():
    text = bag.message_definition("nav_msgs/msg/Path").text
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    # Path uses Header and PoseStamped[]; PoseStamped (sorted first) reaches Header before Path does
    assert names == ["geometry_msgs/PoseStamped", "geometry_msgs/Pose", "geometry_msgs/Point",
                     "geometry_msgs/Quaternion", "std_msgs/Header", "builtin_interfaces/Time"]
    assert text.count(DELIMITER) == len(names)


@pytest.mark.parametrize("type_name", _generator().TYPES)
def test_committed_schemas_parse_with_an_independent_parser(type_name):
    assert type_name in generate_dynamic(type_name, msg_schemas.ros2msg_schema(type_name))


def _fake_prefix(root: Path, package: str, files: dict[str, str]) -> Path:
    (root / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (root / "share" / "ament_index" / "resource_index" / "packages" / package).write_text("")
    for name, text in files.items():
        (root / "share" / package / "msg").mkdir(parents=True, exist_ok=True)
        (root / "share" / package / "msg" / name).write_text(text)
    return root


def test_idl_fallback_and_unknown_types_as_rosbag2(tmp_path, monkeypatch):
    idl = '#include "std_msgs/msg/Header.idl"\nmodule fake_msgs { module msg { struct Thing { long x; }; }; };\n'
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(_fake_prefix(tmp_path / "fake", "fake_msgs", {"Thing.idl": idl})))
    definition = bag.message_definition("fake_msgs/msg/Thing")
    assert definition.encoding == "ros2idl"
    assert definition.text.startswith(DELIMITER + "IDL: fake_msgs/msg/Thing\n" + idl + "\n" + DELIMITER
                                      + "IDL: std_msgs/msg/Header\n")
    assert bag.message_definition("fake_msgs/msg/Missing") == ("unknown", "")
    assert bag.message_definition("no_such_pkg/msg/X") == ("unknown", "")
    with pytest.raises(ValueError):
        bag.message_definition("not a type")


def test_first_prefix_wins_and_a_differing_committed_schema_is_reported(tmp_path, monkeypatch):
    changed = "# a locally modified String\nstring data\nint32 extra\n"
    overlay = _fake_prefix(tmp_path / "overlay", "std_msgs", {"String.msg": changed})
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(overlay))
    warnings = []
    logger = type("Logger", (), {"warning": lambda self, text: warnings.append(text)})()
    assert bag.checked_definition("std_msgs/msg/String", logger) == ("ros2msg", changed)
    assert len(warnings) == 1 and "std_msgs__msg__String.msg" in warnings[0]
    monkeypatch.setenv("AMENT_PREFIX_PATH", "")
    assert bag.checked_definition("std_msgs/msg/String", logger).text == _msg("std_msgs/String")
    assert len(warnings) == 1


# what rosbag2 Jazzy stores for one transient-local publisher as discovered (history is not discovered)
DISCOVERED_LATCHED = """\
- history: unknown
  depth: 0
  reliability: reliable
  durability: transient_local
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false"""


def _discovered(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.UNKNOWN, depth=0, reliability=reliability, durability=durability,
                      deadline=INFINITE, lifespan=INFINITE, liveliness=LivelinessPolicy.AUTOMATIC,
                      liveliness_lease_duration=INFINITE)


def test_offered_qos_profiles_text_is_yaml_cpp_output():
    assert bag.qos_profiles_yaml([_discovered()]) == DISCOVERED_LATCHED
    assert bag.qos_profiles_yaml([]) == "[]"
    two = bag.qos_profiles_yaml([_discovered(), _discovered(ReliabilityPolicy.BEST_EFFORT)])
    parsed = yaml.safe_load(two)
    assert [p["reliability"] for p in parsed] == ["reliable", "best_effort"]
    assert parsed[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}


def test_qos_profiles_read_back_including_older_integer_bags():
    (profile,) = bag.qos_profiles_from_yaml(DISCOVERED_LATCHED)
    assert (profile.reliability, profile.durability, profile.history) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, HistoryPolicy.UNKNOWN)
    assert profile.deadline.nanoseconds == 2**63 - 1
    humble = DISCOVERED_LATCHED.replace("unknown", "3").replace("reliable", "2").replace(
        "transient_local", "2").replace("liveliness: automatic", "liveliness: 1")
    (old,) = bag.qos_profiles_from_yaml(humble)
    assert (old.reliability, old.durability) == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)
    assert bag.qos_profiles_from_yaml("") == []
    with pytest.raises(ValueError):
        bag.qos_profiles_from_yaml("history: keep_last")


def test_recording_request_matches_every_offer():
    latched = bag.adapt_request_to_offers([_discovered(), _discovered()], depth=1000)
    assert (latched.reliability, latched.durability, latched.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 1000)
    mixed = bag.adapt_request_to_offers(
        [_discovered(), _discovered(ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)], depth=5)
    assert (mixed.reliability, mixed.durability) == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)


def test_replay_offer_is_the_recorded_one_when_publishers_agreed():
    offer = bag.adapt_offer_to_recorded_offers([_discovered(), _discovered()])
    assert (offer.reliability, offer.durability, offer.history, offer.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, HistoryPolicy.KEEP_LAST, 10)
    disagreeing = bag.adapt_offer_to_recorded_offers(
        [_discovered(), _discovered(durability=DurabilityPolicy.VOLATILE)])
    assert (disagreeing.reliability, disagreeing.durability) == (ReliabilityPolicy.RELIABLE,
                                                                 DurabilityPolicy.VOLATILE)

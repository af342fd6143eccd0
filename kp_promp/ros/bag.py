"""MCAP bags exactly as rosbag2 (Jazzy, rosbag2_storage_mcap 0.26) writes them, and a reader for them.

File format (checked against rosbag2's sources: ``rosbag2_storage_mcap/src/mcap_storage.cpp``,
``rosbag2_cpp/.../local_message_definition_source.cpp``, ``rosbag2_storage/src/rosbag2_storage/qos.cpp``,
``rosbag2_storage/yaml.hpp``, ``rosbag2_transport/.../recorder.cpp``):

- Header profile ``ros2``. One Schema per type: name ``pkg/msg/Type``, encoding ``ros2msg``, data = the
  type's installed .msg text, then each dependency once, depth first with every type's dependencies in
  sorted order, as ``"\\n" + "=" * 80 + "\\nMSG: pkg/Type\\n" + its .msg text``
  (:func:`message_definition`). Without a .msg file rosbag2 falls back to ``ros2idl``, then to
  ``unknown`` with no text; so does this module.
- One Channel per topic: message encoding ``cdr``; metadata ``offered_qos_profiles`` (the publishers'
  offered QoS as yaml-cpp dumps them, see :func:`qos_profiles_yaml`) and ``topic_type_hash``
  (REP-2011 ``RIHS01_...``).
- Messages: the serialized CDR bytes as received; log time = receive time, publish time = the
  publisher's source timestamp (rosbag2 Jazzy, ``--use-sim-time`` aside).
- Chunked (768 KiB uncompressed, rosbag2's default), with message indexes and a summary; on close a
  Metadata record ``rosbag2`` with ``serialized_metadata`` (the bag metadata, version 9), which
  ``ros2 bag info`` reads from a bare .mcap file. A bag *directory* (a path not ending in ``.mcap``)
  gets the rosbag2 layout: ``<dir>/<dir name>_0.mcap`` and ``<dir>/metadata.yaml``.

Deliberate differences from rosbag2's defaults, none of which a reader depends on: chunks are
compressed with zstd unless ``compression="none"`` (rosbag2's default is none), chunk CRCs are written
(rosbag2 sets ``noChunkCRC``), and messages carry a per-channel sequence number from 1 (rosbag2 Jazzy
writes 0; the MCAP spec asks non-zero sequences to be unique and increasing per channel), so a reader
can tell a gap in the file.

Every write reaches the OS at once (no user-space buffer): a killed writer leaves every finished
chunk readable, and :func:`read_raw` / :func:`bag_summary` recover them (a damaged file raises
:class:`BagCorruptError` in strict mode, naming what could be recovered).

API: :class:`BagWriter` (``add_topic``, ``write`` of ROS messages or CDR bytes, ``flush``, ``close``);
:func:`read_messages` -> ``(topic, message, log_time_ns)``; :func:`read_raw` -> :class:`RawMessage`
(bytes and both times, for replay); :func:`bag_summary` -> :class:`BagSummary` (topics, types, QoS,
counts, span, damage); :func:`message_definition` / :func:`checked_definition`; QoS helpers.
"""

from __future__ import annotations

import argparse
import heapq
import importlib
import io
import json
import logging
import os
import re
import signal
import struct
import sys
import threading
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple, Sequence

import yaml
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import MAGIC_SIZE, StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType, Writer
from rclpy.duration import Duration
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.utilities import remove_ros_args

import msg_schemas

__all__ = [
    "BagCorruptError", "BagMessage", "BagSummary", "BagWriter", "DEFAULT_CHUNK_SIZE", "MessageDefinition",
    "RawMessage", "TopicInfo", "adapt_offer_to_recorded_offers", "adapt_request_to_offers", "bag_summary",
    "checked_definition", "message_class", "message_definition", "qos_from_dict", "qos_profiles_from_yaml",
    "qos_profiles_yaml", "qos_to_dict", "read_messages", "read_raw", "resolve_bag_file", "type_hash",
    "type_name_of", "yaml_cpp_dump",
]

DEFAULT_CHUNK_SIZE = 768 * 1024  # mcap::McapWriterOptions::chunkSize, rosbag2's default
COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
METADATA_VERSION = 9  # rosbag2 Jazzy: QoS policies as strings, offered_qos_profiles a list
DEFAULT_QOS_DEPTH = 10  # rmw_qos_profile_default.depth, what rosbag2 gives replayed and default offers

_log = logging.getLogger(__name__)

# ----------------------------------------------------------------------------------------------
# Message definitions: rosbag2's LocalMessageDefinitionSource::get_full_text, from installed files

# the field type of a .msg line ("foo_msgs/Bar" in "foo_msgs/Bar[] bar"), rosbag2's MSG_FIELD_TYPE_REGEX
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
# an included type of an .idl file, rosbag2's IDL_FIELD_TYPE_REGEX
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVE_TYPES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                              "int32", "uint32", "int64", "uint64", "string"})
_ROS_NAME = "[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$")
_MAX_DEPTH = 50  # ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH


class MessageDefinition(NamedTuple):
    """A schema as stored in MCAP: ``encoding`` (``ros2msg``, ``ros2idl`` or ``unknown``) and ``text``."""

    encoding: str
    text: str


class DefinitionNotFoundError(LookupError):
    """No installed interface file for a type (or one of its dependencies)."""


def _ament_prefixes() -> list[Path]:
    """Install prefixes to search, as ament_index does, plus this interpreter's prefix.

    The ROS wheels install the interface files under the virtual environment's prefix and set no
    AMENT_PREFIX_PATH, so ``sys.prefix`` comes last.
    """
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if Path(sys.prefix) not in prefixes:
        prefixes.append(Path(sys.prefix))
    return prefixes


def _split_type_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/Type`` or ``pkg/ns/Type`` -> (package, namespace, type); ``ValueError`` otherwise."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"not a ROS interface type name: {type_name!r} (expected pkg/msg/Type)")
    package, namespace, name = match.groups()
    return package, namespace or "msg", name


def _interface_file(type_name: str, extension: str) -> Path:
    """The installed ``.msg``/``.idl``/``.json`` file of a type (ament_index's share directory lookup)."""
    package, namespace, name = _split_type_name(type_name)
    for prefix in _ament_prefixes():
        if (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            path = prefix / "share" / package / namespace / f"{name}{extension}"
            if path.is_file():
                return path
            raise DefinitionNotFoundError(f"{type_name}: no {path}")
    raise DefinitionNotFoundError(f"{type_name}: package {package!r} is not installed")


def _dependencies(text: str, extension: str, package: str) -> set[str]:
    """Types a .msg/.idl text refers to; unqualified .msg types belong to ``package``."""
    if extension == ".idl":
        return set(_IDL_INCLUDE.findall(text))
    found = (name for name in _MSG_FIELD_TYPE.findall(text) if name not in _PRIMITIVE_TYPES)
    return {name if "/" in name else f"{package}/{name}" for name in found}


def _delimiter(kind: str, type_name: str) -> str:
    return "=" * 80 + f"\n{kind}: {type_name}\n"


def _full_text(root: str, extension: str) -> str:
    """The root's text, then every dependency once after its delimiter (depth first, sorted)."""
    kind = "IDL" if extension == ".idl" else "MSG"
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"reached max recursion depth resolving definition of {root}")
        text = _interface_file(type_name, extension).read_bytes().decode("utf-8")
        result = text
        for dependency in sorted(_dependencies(text, extension, _split_type_name(type_name)[0])):
            if dependency not in seen:
                seen.add(dependency)
                result += "\n" + _delimiter(kind, dependency) + append(dependency, depth - 1)
        return result

    text = append(root, _MAX_DEPTH)
    return text if extension == ".msg" else _delimiter(kind, root) + text


def message_definition(type_name: str) -> MessageDefinition:
    """The full definition of ``type_name`` from the installed interface files, as rosbag2 builds it.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``).

    Returns
    -------
    MessageDefinition
        ``ros2msg`` text; ``ros2idl`` when a .msg file is missing (rosbag2's fallback); ``unknown``
        with empty text when neither is installed.
    """
    for extension, encoding in ((".msg", "ros2msg"), (".idl", "ros2idl")):
        try:
            return MessageDefinition(encoding, _full_text(type_name, extension))
        except DefinitionNotFoundError:
            continue
    return MessageDefinition("unknown", "")


def _normalized(type_name: str) -> str:
    package, namespace, name = _split_type_name(type_name)
    return f"{package}/{namespace}/{name}"


def checked_definition(type_name: str, logger: Any = _log) -> MessageDefinition:
    """:func:`message_definition`, verified against the committed text in ``msg_schemas`` if there is one.

    The installed definition wins when they differ (it is what the type support on the wire was
    generated from) and the difference is logged; the committed text is used when the interface
    files are not installed.
    """
    installed = message_definition(type_name)
    try:
        committed = msg_schemas.ros2msg_schema(_normalized(type_name))
    except FileNotFoundError:
        return installed
    if installed.encoding == "unknown":
        return MessageDefinition("ros2msg", committed)
    if installed.text != committed:
        logger.warning(f"installed definition of {type_name} differs from msg_schemas/"
                       f"{msg_schemas.ros2msg_file_name(_normalized(type_name))}; recording the installed one "
                       "(regenerate with tools/gen_msg_schemas.py)")
    return installed


def type_hash(type_name: str) -> str:
    """The REP-2011 type hash (``RIHS01_...``) from the installed ``.json`` type description, or ``""``."""
    try:
        description = json.loads(_interface_file(type_name, ".json").read_text(encoding="utf-8"))
    except (DefinitionNotFoundError, ValueError):
        return ""
    wanted = _normalized(type_name)
    return next((entry["hash_string"] for entry in description.get("type_hashes", [])
                 if entry.get("type_name") == wanted), "")


def message_class(type_name: str) -> type:
    """The Python class of a ROS message type, e.g. ``sensor_msgs/msg/JointState``."""
    package, namespace, name = _split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError) as error:
        raise TypeError(f"message type {type_name} is not installed for Python ({error})") from None


def type_name_of(message: Any) -> str:
    """``pkg/msg/Type`` of a ROS message instance (its class lives in ``pkg.msg._type``)."""
    module = type(message).__module__.split(".")
    if len(module) < 2 or not hasattr(type(message), "_TYPE_SUPPORT"):
        raise TypeError(f"{type(message).__name__} is not a ROS message")
    return f"{module[0]}/{module[1]}/{type(message).__name__}"


# ----------------------------------------------------------------------------------------------
# QoS profiles as rosbag2 stores them (offered_qos_profiles, metadata version 9)

_INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE = {9223372036, 854775807}
_POLICIES = (("history", HistoryPolicy), ("reliability", ReliabilityPolicy), ("durability", DurabilityPolicy),
             ("liveliness", LivelinessPolicy))
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def _rmw_time(duration: Duration) -> dict[str, int]:
    seconds, nanoseconds = divmod(duration.nanoseconds, 10**9)
    return {"sec": seconds, "nsec": nanoseconds}


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """A QoS profile as rosbag2's ``convert<Rosbag2QoS>::encode`` (version 9) lays it out."""
    return {
        "history": profile.history.name.lower(),
        "depth": profile.depth,
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _rmw_time(profile.deadline),
        "lifespan": _rmw_time(profile.lifespan),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _rmw_time(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def _policy(enum: type, value: Any) -> Any:
    """A policy from a version-9 string ("reliable") or an older integer (rmw enum value)."""
    return enum(value) if isinstance(value, int) else enum[str(value).upper()]


def qos_from_dict(entry: dict[str, Any]) -> QoSProfile:
    """The inverse of :func:`qos_to_dict`; also reads the integer policies of bags older than Jazzy."""
    policies = {name: _policy(enum, entry[name]) for name, enum in _POLICIES}
    durations = {name: Duration(seconds=entry[name]["sec"], nanoseconds=entry[name]["nsec"])
                 for name in _DURATIONS}
    return QoSProfile(depth=int(entry.get("depth", 0)), **policies, **durations,
                      avoid_ros_namespace_conventions=bool(entry.get("avoid_ros_namespace_conventions", False)))


def qos_profiles_yaml(profiles: Sequence[QoSProfile]) -> str:
    """The ``offered_qos_profiles`` text: ``YAML::Dump`` of the list, byte for byte as rosbag2 writes it."""
    return yaml_cpp_dump([qos_to_dict(profile) for profile in profiles])


def _yaml_problem(error: yaml.YAMLError) -> str:
    """A YAML error on one line: the problem and where (PyYAML's own text spans several lines)."""
    if isinstance(error, yaml.MarkedYAMLError):
        problem = error.problem or error.context or "invalid YAML"
        mark = error.problem_mark or error.context_mark
        return f"{problem} (line {mark.line + 1}, column {mark.column + 1})" if mark else problem
    return str(error).splitlines()[0] if str(error) else type(error).__name__


def _safe_load(text: str, what: str) -> Any:
    """``yaml.safe_load``; ValueError naming ``what`` if the text is not YAML."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f"{what} is not valid YAML: {_yaml_problem(error)}") from None


def qos_profiles_from_yaml(text: str) -> list[QoSProfile]:
    """Parse ``offered_qos_profiles`` metadata (empty text: no profiles).

    Raises
    ------
    ValueError
        If the text is not YAML, not a list, or an entry is not a QoS profile as rosbag2 writes it.
    """
    entries = _safe_load(text, "offered_qos_profiles") if text.strip() else []
    if not isinstance(entries, list):
        raise ValueError(f"offered_qos_profiles is not a YAML list: {text[:80]!r}")
    profiles = []
    for index, entry in enumerate(entries):
        try:
            profiles.append(qos_from_dict(entry))
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise ValueError(f"offered_qos_profiles[{index}] is not a QoS profile ({type(error).__name__}: "
                             f"{error}): {str(entry)[:80]!r}") from None
    return profiles


def adapt_request_to_offers(offers: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """The subscription QoS that matches every offer (rosbag2's ``Rosbag2QoS::adapt_request_to_offers``).

    Reliable only if every publisher is reliable, transient local only if every publisher is (so
    latched messages are received); deadline and liveliness stay unspecified, which matches any
    offer. ``depth`` is the subscription's history (keep last).
    """
    best_effort = any(o.reliability != ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _compatibility(profile: QoSProfile) -> tuple:
    return (profile.reliability, profile.durability, profile.deadline.nanoseconds, profile.liveliness,
            profile.liveliness_lease_duration.nanoseconds)


def adapt_offer_to_recorded_offers(recorded: Sequence[QoSProfile]) -> QoSProfile:
    """The publisher QoS for replay (rosbag2's ``Rosbag2QoS::adapt_offer_to_recorded_offers``).

    The recorded offer when every recorded publisher offered the same compatibility policies
    (history set to keep last 10: discovery does not report history), else the default offer.
    """
    if not recorded or len({_compatibility(p) for p in recorded}) != 1:
        return QoSProfile(depth=DEFAULT_QOS_DEPTH)
    first = recorded[0]
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_QOS_DEPTH, reliability=first.reliability,
                      durability=first.durability, deadline=first.deadline, lifespan=first.lifespan,
                      liveliness=first.liveliness, liveliness_lease_duration=first.liveliness_lease_duration,
                      avoid_ros_namespace_conventions=first.avoid_ros_namespace_conventions)


# ----------------------------------------------------------------------------------------------
# A YAML emitter in yaml-cpp's block style, for the few shapes rosbag2 dumps

_PLAIN = re.compile(r"^[A-Za-z0-9_/.\-][A-Za-z0-9_/.\- ]*$")
_NOT_PLAIN = re.compile(r"^(~|null|true|false|yes|no|on|off|[-+]?[0-9.][0-9._eE+\-]*)$", re.IGNORECASE)


def _yaml_scalar(value: Any) -> str:
    if value is None or value == {}:  # yaml-cpp writes an empty (null) node as ~
        return "~"
    if value == []:
        return "[]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if _PLAIN.match(text) and not _NOT_PLAIN.match(text) and not text.endswith(" "):
        return text
    return json.dumps(text)


def _is_block(value: Any) -> bool:
    return isinstance(value, (dict, list)) and len(value) > 0


def _yaml_lines(value: dict | list, indent: int) -> list[str]:
    pad = " " * indent
    lines: list[str] = []
    if isinstance(value, dict):
        for key, item in value.items():
            if _is_block(item):
                lines.append(f"{pad}{key}:")
                lines += _yaml_lines(item, indent + 2)
            else:
                lines.append(f"{pad}{key}: {_yaml_scalar(item)}")
        return lines
    for item in value:
        if _is_block(item):
            nested = _yaml_lines(item, indent + 2)
            lines.append(f"{pad}- {nested[0][indent + 2:]}")
            lines += nested[1:]
        else:
            lines.append(f"{pad}- {_yaml_scalar(item)}")
    return lines


def yaml_cpp_dump(value: Any) -> str:
    """``YAML::Dump`` of nested dicts/lists/scalars: block style, 2-space indent, no final newline."""
    return "\n".join(_yaml_lines(value, 0)) if _is_block(value) else _yaml_scalar(value)


# ----------------------------------------------------------------------------------------------
# Writer


class _DirectFile:
    """A write-only file whose every ``write`` goes straight to the OS (``os.write``).

    The mcap writer emits whole records and whole chunks, so a process killed at any moment
    leaves all finished chunks in the file; a buffered file would lose up to its buffer.
    """

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._position = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view):]
        self._position += len(data)
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        """Nothing to flush: nothing is buffered."""

    def close(self) -> None:
        os.close(self._fd)


@dataclass
class _WriterTopic:
    channel_id: int
    type_name: str
    qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0


class BagWriter:
    """Write ROS messages (or their CDR bytes) to an MCAP bag as rosbag2 does. Not thread-safe.

    Parameters
    ----------
    path : str or Path
        ``something.mcap`` for a single file, otherwise a bag directory to create (rosbag2 layout:
        ``<dir>/<dir name>_0.mcap`` plus ``metadata.yaml`` on close). Existing files are never
        overwritten (``FileExistsError``).
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Uncompressed bytes after which a chunk is closed, compressed and written.
    logger : object with ``warning``, optional
        Where definition mismatches are reported (an rclpy or ``logging`` logger).

    Examples
    --------
    >>> with BagWriter("run.mcap") as bag:                          # doctest: +SKIP
    ...     bag.write("/joint_states", JointState(name=["a"]), log_time=1_000)
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE, logger: Any = _log):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, not {compression!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, not {chunk_size}")
        target = Path(path)
        self.bag_directory = None if target.suffix == ".mcap" else target
        if self.bag_directory is not None:
            self.bag_directory.mkdir(parents=True, exist_ok=True)
            if any(self.bag_directory.iterdir()):
                raise FileExistsError(f"bag directory {self.bag_directory} exists and is not empty")
            target = self.bag_directory / f"{self.bag_directory.name}_0.mcap"
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
        self.path = target
        self._logger = logger
        self._file = _DirectFile(target)
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._mcap.start(profile="ros2", library=f"kp_promp mcap_recorder; {LIBRARY_IDENTIFIER}")
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _WriterTopic] = {}
        self._start_time: int | None = None
        self._end_time = 0
        self._closed = False

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {topic: info.count for topic, info in self._topics.items()}

    @property
    def topics(self) -> dict[str, str]:
        """Topic -> type of the topics added so far."""
        return {topic: info.type_name for topic, info in self._topics.items()}

    def add_topic(self, topic: str, type_name: str, offered_qos: Sequence[QoSProfile] = (),
                  topic_type_hash: str | None = None) -> None:
        """Create the channel of ``topic`` (and the schema of its type, once per type).

        Parameters
        ----------
        topic : str
            Absolute topic name.
        type_name : str
            ``pkg/msg/Type``.
        offered_qos : sequence of QoSProfile
            The publishers' offered QoS, stored as ``offered_qos_profiles``; empty means one default
            publisher (reliable, volatile, keep last 10).
        topic_type_hash : str, optional
            ``RIHS01_...``; looked up in the installed type description if not given.
        """
        if topic in self._topics:
            raise ValueError(f"topic {topic} was already added (as {self._topics[topic].type_name})")
        type_name = _normalized(type_name)
        if type_name not in self._schemas:
            definition = checked_definition(type_name, self._logger)
            self._schemas[type_name] = self._mcap.register_schema(
                name=type_name, encoding=definition.encoding, data=definition.text.encode("utf-8"))
        qos = [qos_to_dict(p) for p in (offered_qos or [QoSProfile(depth=DEFAULT_QOS_DEPTH)])]
        type_hash_text = type_hash(type_name) if topic_type_hash is None else topic_type_hash
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": yaml_cpp_dump(qos), "topic_type_hash": type_hash_text})
        self._topics[topic] = _WriterTopic(channel_id, type_name, qos, type_hash_text)

    def write(self, topic: str, message: Any, log_time: int, publish_time: int | None = None) -> None:
        """Write one message.

        Parameters
        ----------
        topic : str
            Its topic; added on first use when ``message`` is a ROS message.
        message : ROS message or bytes
            The message, or its serialized CDR bytes (then the topic must have been added).
        log_time : int
            Receive time, nanoseconds.
        publish_time : int, optional
            Publish time, nanoseconds (defaults to ``log_time``).
        """
        if self._closed:
            raise ValueError(f"{self.path} is closed")
        if isinstance(message, (bytes, bytearray, memoryview)):
            data = bytes(message)
        else:
            type_name = type_name_of(message)
            if topic not in self._topics:
                self.add_topic(topic, type_name)
            if self._topics[topic].type_name != type_name:
                raise TypeError(f"{topic} carries {self._topics[topic].type_name}, not {type_name}")
            data = serialize_message(message)
        info = self._topics.get(topic)
        if info is None:
            raise KeyError(f"topic {topic} has not been added (call add_topic before writing bytes)")
        info.count += 1
        self._mcap.add_message(channel_id=info.channel_id, log_time=log_time, data=data,
                               publish_time=log_time if publish_time is None else publish_time,
                               sequence=info.count)
        self._start_time = log_time if self._start_time is None else min(self._start_time, log_time)
        self._end_time = max(self._end_time, log_time)

    def flush(self) -> None:
        """Close the current chunk (if it holds messages) and write it, so a crash cannot lose it."""
        self._mcap.flush()

    def close(self) -> None:
        """Write the rosbag2 metadata, the summary and the indexes, and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            metadata = self._bag_metadata()
            self._mcap.flush()  # the last chunk first: the metadata describes the data before it
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": yaml_cpp_dump(metadata)})
            self._mcap.finish()
        finally:
            self._file.close()
        if self.bag_directory is not None:
            text = yaml_cpp_dump({"rosbag2_bagfile_information": metadata})
            (self.bag_directory / "metadata.yaml").write_text(text + "\n", encoding="utf-8")

    def _bag_metadata(self) -> dict[str, Any]:
        """``rosbag2_storage::BagMetadata`` (version 9) in the key order of its YAML encoder."""
        start = self._start_time or 0
        count = sum(info.count for info in self._topics.values())
        span = {"starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": self._end_time - start if count else 0}}
        topics = [{"topic_metadata": {"name": topic, "type": info.type_name, "serialization_format": "cdr",
                                      "offered_qos_profiles": info.qos, "type_description_hash": info.type_hash},
                   "message_count": info.count} for topic, info in self._topics.items()]
        return {"version": METADATA_VERSION, "storage_identifier": "mcap", "duration": span["duration"],
                "starting_time": span["starting_time"], "message_count": count,
                "topics_with_message_count": topics, "compression_format": "", "compression_mode": "",
                "relative_file_paths": [self.path.name],
                "files": [{"path": self.path.name, **span, "message_count": count}],
                "custom_data": {}, "ros_distro": os.environ.get("ROS_DISTRO", "jazzy")}


# ----------------------------------------------------------------------------------------------
# Reader


class RawMessage(NamedTuple):
    """A message as stored: its topic, CDR bytes, times (ns), sequence and type."""

    topic: str
    data: bytes
    log_time: int
    publish_time: int
    sequence: int
    type_name: str


class BagMessage(NamedTuple):
    """A deserialized message: ``(topic, message, log_time)`` with ``log_time`` in nanoseconds."""

    topic: str
    message: Any
    log_time: int


@dataclass(frozen=True)
class TopicInfo:
    """What a bag holds for one topic."""

    topic: str
    type_name: str
    message_count: int
    offered_qos_profiles: str = ""
    type_hash: str = ""
    message_encoding: str = "cdr"

    def qos_profiles(self) -> list[QoSProfile]:
        """The recorded publishers' offered QoS."""
        return qos_profiles_from_yaml(self.offered_qos_profiles)


@dataclass(frozen=True)
class BagSummary:
    """Topics, counts and time span of a bag; ``problems`` lists any damage found."""

    path: Path
    topics: dict[str, TopicInfo]
    start_time: int
    end_time: int
    problems: tuple[str, ...] = ()

    @property
    def complete(self) -> bool:
        """True when the file is intact (closed cleanly, nothing unreadable found)."""
        return not self.problems

    @property
    def message_count(self) -> int:
        return sum(info.message_count for info in self.topics.values())

    @property
    def duration(self) -> int:
        """Log time span, nanoseconds."""
        return self.end_time - self.start_time if self.message_count else 0

    def counts(self) -> dict[str, int]:
        """Messages per topic."""
        return {topic: info.message_count for topic, info in self.topics.items()}

    def __str__(self) -> str:
        lines = [f"{self.path}: {self.message_count} messages, {self.duration / 1e9:.3f} s"
                 + ("" if self.complete else " (DAMAGED: " + "; ".join(self.problems) + ")")]
        width = max((len(topic) for topic in self.topics), default=0)
        lines += [f"  {topic:<{width}}  {info.type_name}  {info.message_count}"
                  for topic, info in sorted(self.topics.items())]
        return "\n".join(lines)


class BagCorruptError(Exception):
    """A bag is truncated or corrupt. ``recovered`` counts the readable messages per topic."""

    def __init__(self, path: Path, problems: Sequence[str], recovered: dict[str, int]):
        self.path = Path(path)
        self.problems = tuple(problems)
        self.recovered = dict(recovered)
        per_topic = ", ".join(f"{topic}: {count}" for topic, count in sorted(self.recovered.items()))
        super().__init__(f"{self.path} is damaged: {'; '.join(self.problems)}. "
                         f"{sum(self.recovered.values())} messages can be recovered ({per_topic or 'none'}); "
                         "read with strict=False to use them")


def _metadata_file_names(metadata: Path) -> list[str]:
    """``relative_file_paths`` of a rosbag2 ``metadata.yaml``; ValueError if the file is not one."""
    try:
        text = metadata.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(f"{metadata} is not a rosbag2 metadata file: not UTF-8 text ({error.reason})") from None
    info = _safe_load(text, str(metadata)) or {}
    if not isinstance(info, dict):
        raise ValueError(f"{metadata} is not a rosbag2 metadata file: a YAML {type(info).__name__}, not a mapping")
    bag_info = info.get("rosbag2_bagfile_information") or {}
    if not isinstance(bag_info, dict):
        raise ValueError(f"{metadata}: rosbag2_bagfile_information is a {type(bag_info).__name__}, not a mapping")
    names = bag_info.get("relative_file_paths") or []
    if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
        raise ValueError(f"{metadata}: relative_file_paths is not a list of file names: {str(names)[:80]!r}")
    return names


def resolve_bag_file(path: str | os.PathLike) -> Path:
    """The .mcap file of ``path``: the file itself, or the one file of a bag directory.

    Raises
    ------
    FileNotFoundError
        If there is nothing at ``path``.
    ValueError
        If the directory does not hold exactly one .mcap file, or its ``metadata.yaml`` is damaged.
    """
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise FileNotFoundError(f"no bag at {path}")
    metadata = path / "metadata.yaml"
    if metadata.is_file():
        files = [path / Path(name).name for name in _metadata_file_names(metadata)]
    else:
        files = sorted(path.glob("*.mcap"))
    if len(files) != 1 or files[0].suffix != ".mcap":
        raise ValueError(f"{path}: expected one .mcap file in the bag, found {[f.name for f in files]}")
    return files[0]


@dataclass
class _ReadState:
    """What a read has seen: records it needs to decode messages, damage, and counts."""

    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    counts: Counter = field(default_factory=Counter)
    orphans: Counter = field(default_factory=Counter)  # messages whose channel record was lost, per channel

    def keep(self, record: Any) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record


def _intact_summary(stream: io.BufferedReader, size: int) -> Any:
    """The summary section of a cleanly closed file, or None (no footer, no index, unreadable)."""
    if size < 2 * MAGIC_SIZE:
        return None
    stream.seek(size - MAGIC_SIZE)
    if stream.read(MAGIC_SIZE) != MCAP0_MAGIC:
        return None
    stream.seek(0)
    try:
        summary = SeekingReader(stream).get_summary()
    except (McapError, ValueError, struct.error, EOFError):
        return None
    if summary is None or not summary.chunk_indexes or not summary.channels:
        return None
    return summary


def _chunk_records(chunk: Chunk, offset: int, state: _ReadState) -> list[Any]:
    """The records of a chunk, or none (and a problem noted) if it is corrupt."""
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except Exception as error:  # zstd/lz4 errors, CRC mismatches, garbage records: all mean damage
        state.problems.append(f"chunk at byte {offset} is corrupt ({type(error).__name__}: {error}); "
                              "its messages are lost")
        return []


def _indexed_messages(stream: io.BufferedReader, summary: Any, topics: set[str] | None,
                      state: _ReadState) -> Iterator[Message]:
    """Messages of an indexed file in log-time order (ties in file order), skipping corrupt chunks."""
    state.schemas.update(summary.schemas)
    state.channels.update(summary.channels)
    wanted = {cid for cid, ch in summary.channels.items() if topics is None or ch.topic in topics}
    queue: list[tuple] = []
    for index in summary.chunk_indexes:
        if not index.message_index_offsets or wanted & set(index.message_index_offsets):
            queue.append((index.message_start_time, 0, index.chunk_start_offset, 0, index))
    heapq.heapify(queue)
    while queue:
        _, kind, offset, _, item = heapq.heappop(queue)
        if kind == 1:
            yield item
            continue
        stream.seek(offset)
        try:
            chunk = next(StreamReader(stream, skip_magic=True, emit_chunks=True).records)
        except Exception as error:
            state.problems.append(f"chunk at byte {offset} is unreadable ({type(error).__name__}: {error})")
            continue
        for index_in_chunk, record in enumerate(_chunk_records(chunk, offset, state)):
            state.keep(record)
            if isinstance(record, Message) and record.channel_id in wanted:
                heapq.heappush(queue, (record.log_time, 1, offset, index_in_chunk, record))


_OPCODES = frozenset(int(op) for op in Opcode)


def _linear_messages(stream: io.BufferedReader, size: int, state: _ReadState) -> Iterator[Message]:
    """Messages in file order, record by record, recovering all that precede the damage.

    A record whose length runs past the end of the file means the file was truncated (a killed
    writer); a chunk that fails to decompress or its CRC is skipped; unrecognised bytes end the
    scan, since nothing after them can be trusted to start a record.
    """
    stream.seek(0)
    if stream.read(MAGIC_SIZE) != MCAP0_MAGIC:
        state.problems.append("not an MCAP file (bad magic)")
        return
    offset = MAGIC_SIZE
    while True:
        header = stream.read(9)
        if len(header) < 9:
            state.problems.append(f"truncated at byte {offset}: the file was not closed (no summary)")
            return
        opcode, length = struct.unpack("<BQ", header)
        if opcode not in _OPCODES:
            state.problems.append(f"unrecognised data at byte {offset}")
            return
        if offset + 9 + length > size:
            state.problems.append(f"truncated at byte {offset}: {opcode_name(opcode)} record of {length} bytes, "
                                  f"{size - offset - 9} present")
            return
        payload = stream.read(length)
        if opcode == Opcode.FOOTER:
            return
        if opcode in (Opcode.CHUNK, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            yield from _records_messages(header + payload, offset, state)
        offset += 9 + length


def opcode_name(opcode: int) -> str:
    """Name of an MCAP record opcode (for messages)."""
    return Opcode(opcode).name.lower() if opcode in _OPCODES else f"0x{opcode:02x}"


def _records_messages(blob: bytes, offset: int, state: _ReadState) -> Iterator[Message]:
    """Parse one top-level record; keep schemas/channels, yield its messages (a chunk's included)."""
    try:
        record = next(StreamReader(io.BytesIO(blob), skip_magic=True, emit_chunks=True).records)
    except Exception as error:
        state.problems.append(f"{opcode_name(blob[0])} record at byte {offset} is corrupt "
                              f"({type(error).__name__}: {error})")
        return
    records = _chunk_records(record, offset, state) if isinstance(record, Chunk) else [record]
    for item in records:
        state.keep(item)
        if isinstance(item, Message):
            yield item


def _stored_messages(path: Path, topics: Iterable[str] | None, state: _ReadState) -> Iterator[RawMessage]:
    """Every readable message of the file (log-time order if indexed, else file order)."""
    wanted = None if topics is None else set(topics)
    size = path.stat().st_size
    with open(path, "rb") as stream:
        summary = _intact_summary(stream, size)
        records = (_indexed_messages(stream, summary, wanted, state) if summary is not None
                   else _linear_messages(stream, size, state))
        for record in records:
            channel = state.channels.get(record.channel_id)
            if channel is None:
                state.orphans[record.channel_id] += 1
                continue
            if wanted is not None and channel.topic not in wanted:
                continue
            schema = state.schemas.get(channel.schema_id)
            state.counts[channel.topic] += 1
            yield RawMessage(channel.topic, record.data, record.log_time, record.publish_time, record.sequence,
                             schema.name if schema is not None else "")
    state.problems += [f"{count} messages on channel {channel_id}, whose definition is lost"
                       for channel_id, count in sorted(state.orphans.items())]


def read_raw(path: str | os.PathLike, topics: Iterable[str] | None = None, *, strict: bool = True,
             logger: Any = _log) -> Iterator[RawMessage]:
    """Iterate over the stored messages of a bag, without deserializing them.

    Parameters
    ----------
    path : str or Path
        A .mcap file or a bag directory.
    topics : iterable of str, optional
        Only these topics (default all).
    strict : bool
        If true, a damaged file raises :class:`BagCorruptError`: an unclosed (truncated) file before
        any message, damage found while reading (a corrupt chunk of a file with an intact index)
        when it is met. Either way the error counts every message that can be recovered. If false,
        every readable message is yielded and the damage is logged as a warning.
    logger : object with ``warning``, optional
        Where damage is reported when ``strict`` is false (None: not reported).

    Yields
    ------
    RawMessage
        In log-time order for a cleanly closed file, in file (receive) order for a damaged one.
    """
    path = resolve_bag_file(path)
    if strict:
        summary = bag_summary(path)
        if not summary.complete:
            raise BagCorruptError(path, summary.problems, summary.counts())
    state = _ReadState(path)
    for message in _stored_messages(path, topics, state):
        if strict and state.problems:
            break
        yield message
    if strict and state.problems:  # damage an intact-looking file revealed: count what is readable
        summary = bag_summary(path, verify=True)
        raise BagCorruptError(path, summary.problems, summary.counts())
    for problem in state.problems if logger is not None else ():
        logger.warning(f"{path}: {problem}")


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None, *,
                  strict: bool = True) -> Iterator[BagMessage]:
    """Iterate over a bag's messages as ROS messages: ``(topic, message, log_time_ns)``.

    Same arguments and order as :func:`read_raw`; messages are deserialized with rclpy into the
    installed Python classes of their recorded types.

    Examples
    --------
    >>> for topic, msg, t in read_messages("run.mcap", ["/joint_states"]):   # doctest: +SKIP
    ...     print(t, msg.position)
    """
    classes: dict[str, type] = {}
    for raw in read_raw(path, topics, strict=strict):
        if raw.type_name not in classes:
            classes[raw.type_name] = message_class(raw.type_name)
        yield BagMessage(raw.topic, deserialize_message(raw.data, classes[raw.type_name]), raw.log_time)


def bag_summary(path: str | os.PathLike, *, verify: bool = False) -> BagSummary:
    """Topics, types, counts and time span of a bag, and any damage.

    A cleanly closed file is summarised from its statistics record; a damaged one (or any file
    with ``verify=True``) is read through, which validates every chunk's CRC and counts what is
    recoverable. Never raises for damage; check :attr:`BagSummary.complete`.
    """
    path = resolve_bag_file(path)
    size = path.stat().st_size
    with open(path, "rb") as stream:
        summary = None if verify else _intact_summary(stream, size)
    if summary is not None and summary.statistics is not None:
        stats = summary.statistics
        counts = Counter()
        for channel_id, count in stats.channel_message_counts.items():
            counts[summary.channels[channel_id].topic] += count
        return _summary(path, summary.schemas, summary.channels, counts, stats.message_start_time,
                        stats.message_end_time, [])
    state = _ReadState(path)
    start, end = None, 0
    for message in _stored_messages(path, None, state):
        start = message.log_time if start is None else min(start, message.log_time)
        end = max(end, message.log_time)
    return _summary(path, state.schemas, state.channels, state.counts, start or 0, end, state.problems)


def _summary(path: Path, schemas: dict[int, Schema], channels: dict[int, Channel], counts: Counter,
             start: int, end: int, problems: Sequence[str]) -> BagSummary:
    topics = {}
    for channel in channels.values():
        schema = schemas.get(channel.schema_id)
        topics[channel.topic] = TopicInfo(
            topic=channel.topic, type_name=schema.name if schema is not None else "",
            message_count=counts.get(channel.topic, 0),
            offered_qos_profiles=channel.metadata.get("offered_qos_profiles", ""),
            type_hash=channel.metadata.get("topic_type_hash", ""), message_encoding=channel.message_encoding)
    return BagSummary(path, topics, start, end, tuple(problems))


# ----------------------------------------------------------------------------------------------
# Plumbing shared by the mcap_recorder and mcap_player nodes


def cli_parameter_overrides(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[Parameter]:
    """Parse the non-ROS command line arguments into parameter overrides (options left out are None).

    Overrides win over ``--ros-args -p`` and parameter files, as a command line option should.
    """
    options = parser.parse_args(remove_ros_args(list(argv))[1:])
    return [Parameter(name, value=value) for name, value in vars(options).items() if value not in (None, [])]


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (rclpy's own handlers are to be disabled at init)."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


def string_list_parameter(node: Any, name: str) -> list[str]:
    """A string-array parameter declared without a default; unset (also by ``[]`` in YAML) reads as []."""
    try:
        return list(node.get_parameter(name).value or [])
    except ParameterUninitializedException:
        return []


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m kp_promp.ros.bag BAG [--verify]``: print a bag's summary (like ``ros2 bag info``).

    Exit code 0 for an intact bag, 1 for a damaged one (the report says what can be recovered),
    2 when there is no bag.
    """
    parser = argparse.ArgumentParser(prog="python -m kp_promp.ros.bag", description="Summarise an MCAP bag.")
    parser.add_argument("bag", help=".mcap file or bag directory")
    parser.add_argument("--verify", action="store_true", help="read every chunk and check its CRC")
    args = parser.parse_args(argv)
    try:
        summary = bag_summary(args.bag, verify=args.verify)
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(summary)
    if not summary.complete:
        print(f"recoverable: {summary.message_count} messages (read with strict=False, or play with mcap_player)")
    return 0 if summary.complete else 1


if __name__ == "__main__":
    sys.exit(main())

"""Recorded runs: a rosbag2 (MCAP or sqlite3) read into a :class:`~hcbench_ros.run.RunRecorder`.

rosbags' rosbag2 ``Reader`` opens a bag directory (``metadata.yaml`` with its ``.mcap`` or
``.db3`` files) and also a lone ``.mcap`` or ``.db3`` file. Only the topics the robot's
``ros`` block names are read; messages on every other topic (camera images, laser scans) are
skipped undecoded. A sample that is not valid CDR of its type is skipped and counted, unless
nothing usable is left. Every failure a person can fix is a :class:`BagError` saying what to do.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from hcbench_ros import messages as cdr
from hcbench_ros.config import RosRobot
from hcbench_ros.run import RunRecorder

__all__ = ["BAG_SUFFIXES", "STORAGES", "BagError", "read_bag", "write_bag"]

BAG_SUFFIXES: tuple[str, ...] = (".mcap", ".db3")
"""Files the reader opens on their own, without the bag's ``metadata.yaml``."""

STORAGES: dict[str, StoragePlugin] = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


class BagError(ValueError):
    """A bag that cannot give a summary: unreadable, no odometry topic, wrong types, no poses."""


def _open(path: Path) -> Reader:
    if not path.exists():
        raise BagError(f"{path} does not exist")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise BagError(
                f"{path.name} is a directory without metadata.yaml, so not a rosbag2 directory:"
                " give the directory `ros2 bag record` wrote (metadata.yaml and its .mcap or"
                " .db3 files) or a single .mcap file"
            )
    elif path.suffix not in BAG_SUFFIXES:
        raise BagError(
            f"{path.name} is not a rosbag2: give the bag's directory (with metadata.yaml) or a"
            " single .mcap file"
        )
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags and its storage libraries raise many kinds
        raise BagError(
            f"{path.name} is not a readable rosbag2 ({type(exc).__name__}: {exc}); check that the"
            " recording finished (`ros2 bag record` stopped with Ctrl-C) and the file is complete"
        ) from exc
    return reader


def _distro(reader: Reader, robot: RosRobot) -> str:
    """The distro the bag names (rosbag2 writes it since Jazzy) if known, else the robot's."""
    try:
        recorded = reader.ros_distro
    except Exception:  # a lone storage file may not know it
        recorded = None
    return recorded if recorded in cdr.DISTROS else robot.distro


def _listing(topics: dict[str, str]) -> str:
    if not topics:
        return "the bag has no topics"
    return "its topics: " + ", ".join(
        f"{name} ({msgtype})" for name, msgtype in sorted(topics.items())
    )


def read_bag(path: Path, robot: RosRobot) -> RunRecorder:
    """Read the robot's topics from a rosbag2 into a :class:`RunRecorder`.

    Raises
    ------
    BagError
        When the path is not a readable bag, has no odometry topic under the robot's name
        (the message lists the topics it has), records a topic with another type than the
        protocol names, or holds fewer than two decodable odometry messages.
    """
    path = Path(path)
    reader = _open(path)
    try:
        return _read(reader, path, robot)
    finally:
        reader.close()


def _read(reader: Reader, path: Path, robot: RosRobot) -> RunRecorder:
    recorded = {connection.topic: connection.msgtype for connection in reader.connections}
    wanted = {role: robot.topic_name(spec) for role, spec in robot.topics.roles().items()}
    odometry_topic = wanted["odometry"]
    if odometry_topic not in recorded:
        raise BagError(
            f"{path.name} has no odometry topic {odometry_topic} ({robot.topics.odometry.type});"
            f" {_listing(recorded)}. Set the robot's ros.topics.odometry.name (and the namespace)"
            " to the topic the robot recorded"
        )
    # rosbag2 records each topic's RIHS01 type hash since Iron (none on Humble: "").
    recorded_hashes = {connection.topic: connection.digest for connection in reader.connections}
    distro = _distro(reader, robot)
    roles_by_topic: dict[str, tuple[str, str]] = {}
    for role, topic in wanted.items():
        if topic not in recorded:
            continue  # tf, people and status are optional: the summary says what it had
        expected = getattr(robot.topics, role).type
        if recorded[topic] != expected:
            raise BagError(
                f"topic {topic} has type {recorded[topic]} in {path.name}, the protocol expects"
                f" {expected} for {role}: fix the robot's ros.topics.{role}"
            )
        digest = recorded_hashes.get(topic) or ""
        if digest.startswith("RIHS01_") and digest != (known := cdr.type_hash(expected, distro)):
            # The robot's definition of the type is not ROS 2 <distro>'s: its samples would
            # be read with the wrong layout (the live path dead-letters such samples).
            raise BagError(
                f"topic {topic} was recorded in {path.name} as {expected} with type hash"
                f" {digest}, but ROS 2 {distro}'s {expected} hashes to {known}: the robot's"
                " definition of the type differs. Set the robot's ros.distro to the robot's"
                " ROS 2 release, or record with the standard message package"
            )
        roles_by_topic[topic] = (role, expected)
    recorder = RunRecorder(robot.frames)
    connections = [c for c in reader.connections if c.topic in roles_by_topic]
    decoded_odometry = 0
    try:
        for connection, t_ns, raw in reader.messages(connections=connections):
            role, msgtype = roles_by_topic[connection.topic]
            try:
                message = cdr.decode(raw, msgtype, distro)
            except cdr.CdrError as exc:
                recorder.count_rejected(connection.topic, msgtype, str(exc))
                continue
            recorder.add(role, message, topic=connection.topic, msgtype=msgtype, time_ns=t_ns)
            if role == "odometry":
                decoded_odometry += 1
    except Exception as exc:  # a cut-off storage file fails inside its own library
        # What was read before the damage still counts; the summary notes where it stopped.
        recorder.count_rejected(
            path.name, "rosbag2", f"reading stopped: {type(exc).__name__}: {exc}"
        )
    if decoded_odometry < 2:
        tally = next((t for t in recorder.tallies if t.topic == odometry_topic), None)
        seen = tally.messages if tally else 0
        raise BagError(
            f"{path.name}: odometry topic {odometry_topic} has {seen} message(s), of which"
            f" {decoded_odometry} could be decoded as {robot.topics.odometry.type} (ROS 2"
            f" {distro}); a summary needs at least two poses"
        )
    return recorder


def write_bag(
    path: Path,
    messages: Iterable[tuple[str, str, int, Any]],
    *,
    storage: str = "mcap",
    distro: str = "jazzy",
    type_hashes: Mapping[str, str] | None = None,
) -> Path:
    """Write ``(topic, msgtype, t_ns, message)`` records as a rosbag2 directory at ``path``.

    A message given as ``bytes`` is written as it is (a fixture's broken sample); anything
    else is encoded as CDR of ``msgtype``. ``storage`` is ``"mcap"`` or ``"sqlite3"``.
    ``type_hashes`` (topic -> ``RIHS01_...``) records another type hash than the type's own
    for a topic, as a robot with a changed message definition would. Returns ``path``.
    """
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {', '.join(STORAGES)}, not {storage!r}")
    path = Path(path)
    store = cdr.typestore(distro)
    writer = Writer(path, version=Writer.VERSION_LATEST, storage_plugin=STORAGES[storage])
    connections: dict[tuple[str, str], Any] = {}
    with writer:
        for topic, msgtype, t_ns, message in messages:
            connection = connections.get((topic, msgtype))
            if connection is None:
                given = (type_hashes or {}).get(topic)
                connection = connections[(topic, msgtype)] = writer.add_connection(
                    topic,
                    msgtype,
                    typestore=store,
                    **(
                        {
                            "msgdef": store.generate_msgdef(msgtype, ros_version=2)[0],
                            "rihs01": given,
                        }
                        if given is not None
                        else {}
                    ),
                )
            raw = (
                bytes(message)
                if isinstance(message, bytes | bytearray | memoryview)
                else cdr.encode(message, msgtype, distro)
            )
            writer.write(connection, t_ns, raw)
    return path

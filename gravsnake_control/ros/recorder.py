"""Record ROS 2 topics to an MCAP file that Foxglove, PlotJuggler and ``ros2 bag`` open.

The file is what rosbag2's MCAP storage writes: profile ``ros2``, one schema per message type
in the ``ros2msg`` encoding (the type's ``.msg`` text followed by every type it uses, each in
a ``MSG: pkg/Type`` section), one channel per topic with ``cdr`` messages. The message bytes
are the CDR that rclpy puts on the wire (:func:`rclpy.serialization.serialize_message`, or
the bytes of a ``raw=True`` subscription, which are the same).

* :func:`message_definition` builds the ``ros2msg`` text of a type from the ``.msg`` files
  installed under ``<prefix>/share/<pkg>/msg/``.
* :class:`McapWriter` writes messages (objects or CDR bytes); thread-safe.
* :class:`TopicRecorder` subscribes an rclpy node to topics and feeds a writer.
* :func:`read_back` decodes a file with ``mcap_ros2.reader`` (the check that it opens).

``python -m gravsnake_control.ros.recorder FILE.mcap`` prints a file's topics and message counts.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Iterable
from gravsnake_control.errors import RecorderError  # noqa: F401 - this module's errors

_SEPARATOR = "=" * 80
# Field types of the ROS 2 message language that are not messages.
PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}


def type_name(msg_or_type) -> str:
    """``pkg/msg/Type`` of an rclpy message class or instance (e.g. ``sensor_msgs/msg/JointState``)."""
    cls = msg_or_type if isinstance(msg_or_type, type) else type(msg_or_type)
    pkg = cls.__module__.split(".")[0]
    return f"{pkg}/msg/{cls.__name__}"


def _share_dirs() -> list[Path]:
    """Where installed interface packages keep their .msg files (AMENT_PREFIX_PATH, then sys.prefix)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    out = []
    for p in prefixes:
        d = Path(p) / "share"
        if d.is_dir() and d not in out:
            out.append(d)
    return out


def _msg_file(pkg: str, name: str) -> Path:
    for share in _share_dirs():
        f = share / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            return f
    raise RecorderError(f"no definition of {pkg}/msg/{name}: {pkg}/msg/{name}.msg is not under "
                        f"share/ of {', '.join(map(str, _share_dirs()))}")


def _dependencies(text: str, pkg: str) -> list[str]:
    """``pkg/Type`` of every message type the fields of ``text`` use, in order of appearance."""
    deps = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]          # constants ("uint8 STEP=0") have primitive types
        base = re.sub(r"\[.*\]$", "", ftype)          # arrays: Type[], Type[3], Type[<=3]
        base = re.sub(r"<=\d+$", "", base)            # bounded strings: string<=10
        if base in PRIMITIVES:
            continue
        if "/" in base:
            parts = base.split("/")
            dep = f"{parts[0]}/{parts[-1]}"
        elif base == "Header":
            dep = "std_msgs/Header"
        else:
            dep = f"{pkg}/{base}"
        if dep not in deps:
            deps.append(dep)
    return deps


def message_definition(msg_type) -> str:
    """The ``ros2msg`` schema text of ``msg_type`` (class, instance or ``pkg/msg/Type`` string).

    The type's own ``.msg`` text, then each type it depends on (depth first, each once) after a
    line of 80 ``=`` and ``MSG: pkg/Type``, as rosbag2 writes it.
    """
    name = msg_type if isinstance(msg_type, str) else type_name(msg_type)
    parts = name.split("/")
    if len(parts) not in (2, 3):
        raise RecorderError(f"'{name}' is not a message type name like sensor_msgs/msg/JointState")
    pkg, typ = parts[0], parts[-1]
    main = _msg_file(pkg, typ).read_text()
    sections, seen = [], {f"{pkg}/{typ}"}

    def visit(text: str, owner: str) -> None:
        for dep in _dependencies(text, owner):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, dtyp = dep.split("/")
            body = _msg_file(dpkg, dtyp).read_text()
            sections.append(f"{_SEPARATOR}\nMSG: {dep}\n{body.rstrip()}\n")
            visit(body, dpkg)

    visit(main, pkg)
    return main.rstrip() + "\n" + "".join(sections)


class McapWriter:
    """A ROS 2 MCAP file being written. Use as a context manager, or call :meth:`close`.

    Parameters
    ----------
    path : str or Path
        The file (its folder is created).
    metadata : dict, optional
        ``name -> {key: value}`` metadata records written at the start.
    """

    def __init__(self, path, metadata: dict[str, dict[str, str]] | None = None):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="gravsnake recorder (mcap-python)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._sequence: Counter = Counter()
        self.counts: Counter = Counter()
        self.samples: dict[str, list[bytes]] = {}       # the first ``keep_samples`` of each topic
        self.keep_samples = 20
        self._lock = threading.Lock()
        self._closed = False
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def channel(self, topic: str, msg_type) -> int:
        """The channel id of ``topic`` (registered with its schema on first use)."""
        name = msg_type if isinstance(msg_type, str) else type_name(msg_type)
        with self._lock:
            return self._channel(topic, name)

    def _channel(self, topic: str, name: str) -> int:
        if topic in self._channels:
            if self._types[topic] != name:
                raise RecorderError(f"topic {topic} was registered as {self._types[topic]}, not {name}")
            return self._channels[topic]
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding="ros2msg", data=message_definition(name).encode())
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[name])
        self._types[topic] = name
        return self._channels[topic]

    def write(self, topic: str, msg, log_time: int, publish_time: int | None = None,
              msg_type=None) -> None:
        """Write one message.

        Parameters
        ----------
        topic : str
        msg : rclpy message or bytes
            A message object (serialised here with ``serialize_message``) or its CDR bytes
            (then ``msg_type`` names its type).
        log_time, publish_time : int
            Nanoseconds; ``publish_time`` defaults to ``log_time``.
        """
        if isinstance(msg, (bytes, bytearray, memoryview)):
            if msg_type is None:
                raise RecorderError(f"CDR bytes on {topic} need msg_type")
            data = bytes(msg)
            name = msg_type if isinstance(msg_type, str) else type_name(msg_type)
        else:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg)
            name = type_name(msg)
        with self._lock:
            if self._closed:
                return
            cid = self._channel(topic, name)
            self._sequence[topic] += 1
            self._writer.add_message(cid, log_time=int(log_time), data=data,
                                     publish_time=int(log_time if publish_time is None else publish_time),
                                     sequence=self._sequence[topic])
            self.counts[topic] += 1
            kept = self.samples.setdefault(topic, [])
            if len(kept) < self.keep_samples:
                kept.append(data)

    def add_metadata(self, name: str, data: dict) -> None:
        with self._lock:
            if not self._closed:
                self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def first_stamp(data: bytes) -> int | None:
    """The ``builtin_interfaces/Time`` a CDR message starts with, in ns (None if too short).

    Messages whose first field is a ``std_msgs/Header`` (or a ``Time``, as
    ``rosgraph_msgs/Clock``) carry their stamp in the 8 bytes after the 4-byte encapsulation
    header: ``int32 sec, uint32 nanosec``, in the byte order that header names.
    """
    import struct
    if len(data) < 12:
        return None
    sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nsec


class TopicRecorder:
    """Subscribes ``node`` to topics and writes what arrives to a :class:`McapWriter`.

    Subscriptions are ``raw`` (the CDR bytes as received, no Python deserialisation: cheap at
    500 Hz). ``topics`` holds ``(topic, type, qos, stamped)``: the log time of a ``stamped``
    topic is the stamp its messages start with (:func:`first_stamp`: the simulated time the
    message was made at) plus ``offset`` ns, which the caller moves on between segments so
    that log times keep increasing when the simulator starts again at t = 0; the others
    (``/rosout``, whose stamps are wall-clock time) get the newest stamped log time so far
    (``latest``), so that one file has one time base.
    Each topic's messages are also kept for analysis: ``buffers[topic]`` holds
    ``(log_time_ns, cdr_bytes)``.
    """

    def __init__(self, node, writer: McapWriter | None, topics: Iterable[tuple], keep: bool = True):
        self.node, self.writer = node, writer
        self.offset = 0
        self.enabled = True
        self.latest = 0                     # largest stamped log time so far, ns
        self.buffers: dict[str, list[tuple[int, bytes]]] = {}
        self.types: dict[str, type] = {}
        self._subs = []
        for topic, msg_type, qos, stamped in topics:
            self.types[topic] = msg_type
            self.buffers[topic] = []
            if writer is not None:
                writer.channel(topic, msg_type)
            self._subs.append(node.create_subscription(
                msg_type, topic, self._callback(topic, msg_type, keep, stamped), qos, raw=True))

    def _callback(self, topic: str, msg_type, keep: bool, stamped: bool):
        buf = self.buffers[topic]

        def cb(data: bytes) -> None:
            if not self.enabled:
                return
            t = first_stamp(data) if stamped else None
            if t is None:
                # No stamp of the simulation (/rosout's stamps are wall-clock time): the newest
                # stamped log time of this segment stands for "now".
                t = max(self.latest, self.offset)
            else:
                t += self.offset
                self.latest = max(self.latest, t)
            if keep:
                buf.append((t, data))
            if self.writer is not None:
                self.writer.write(topic, data, t, msg_type=msg_type)
        return cb

    def messages(self, topic: str) -> list[tuple[int, object]]:
        """``(log_time_ns, message)`` of ``topic``, deserialised with rclpy."""
        from rclpy.serialization import deserialize_message
        typ = self.types[topic]
        return [(t, deserialize_message(d, typ)) for t, d in list(self.buffers[topic])]

    def clear(self) -> None:
        for buf in self.buffers.values():
            buf.clear()

    def destroy(self) -> None:
        self.enabled = False
        for s in self._subs:
            self.node.destroy_subscription(s)
        self._subs = []


def read_back(path, topics=None):
    """Decode an MCAP file with mcap_ros2's decoder: yields ``(topic, log_time_ns, message)``.

    The messages are mcap_ros2's dynamic objects, decoded with the file's own schemas (not
    with rclpy), so a schema that does not match the bytes fails here. (The same decoder as
    ``mcap_ros2.reader.read_ros2_messages``, a module mcap-ros2-support 0.6 deprecates.)
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages(topics=topics):
            yield channel.topic, message.log_time, msg


def summary(path) -> dict[str, tuple[str, int]]:
    """``topic -> (type, message count)`` from the file's summary section."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    if s is None:
        raise RecorderError(f"{path} has no summary section (was the recording closed?)")
    counts = s.statistics.channel_message_counts if s.statistics else {}
    return {ch.topic: (s.schemas[ch.schema_id].name, counts.get(cid, 0)) for cid, ch in s.channels.items()}


def same_message(ros_msg, dyn_msg, path: str = "msg") -> list[str]:
    """Differences between an rclpy message and an mcap_ros2 decoded one (empty list: equal)."""
    diffs = []
    if hasattr(ros_msg, "get_fields_and_field_types"):
        for field in ros_msg.get_fields_and_field_types():
            a = getattr(ros_msg, field)
            try:
                b = getattr(dyn_msg, field)
            except AttributeError:
                diffs.append(f"{path}.{field} missing")
                continue
            diffs += same_message(a, b, f"{path}.{field}")
        return diffs
    if isinstance(ros_msg, (list, tuple)) or type(ros_msg).__name__ in ("array", "ndarray"):
        a, b = list(ros_msg), list(dyn_msg)
        if len(a) != len(b):
            return [f"{path}: {len(a)} items, decoded {len(b)}"]
        for k, (x, y) in enumerate(zip(a, b)):
            diffs += same_message(x, y, f"{path}[{k}]")
        return diffs
    if isinstance(ros_msg, float) and ros_msg != ros_msg:
        return [] if dyn_msg != dyn_msg else [f"{path}: nan != {dyn_msg!r}"]
    if isinstance(ros_msg, (bytes, bytearray)) and isinstance(dyn_msg, int):
        ros_msg = ros_msg[0]
    if ros_msg != dyn_msg:
        diffs.append(f"{path}: {ros_msg!r} != {dyn_msg!r}")
    return diffs


def verify(path, counts: dict[str, int], samples: dict[str, list[bytes]], types: dict[str, type]) -> list[str]:
    """Check a closed recording: per topic the message count, and that the first messages are
    byte for byte what was recorded and decode with ``mcap_ros2`` (using the file's schemas) to
    the same values as rclpy's ``deserialize_message``. Returns the problems (empty: all good).
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import deserialize_message

    problems = []
    try:
        found = summary(path)
    except (OSError, RecorderError, Exception) as e:  # noqa: BLE001 - a corrupt file: report it
        return [f"{path} cannot be read: {type(e).__name__}: {e}"]
    for topic, n in counts.items():
        if topic not in found:
            problems.append(f"{topic}: not in the file")
        elif found[topic][1] != n:
            problems.append(f"{topic}: {found[topic][1]} messages in the file, {n} recorded")
    factory = DecoderFactory()
    seen: Counter = Counter()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            topic = channel.topic
            k = seen[topic]
            seen[topic] += 1
            want = samples.get(topic, [])
            if k >= len(want):
                continue
            if message.data != want[k]:
                problems.append(f"{topic}: message {k} differs from what was recorded")
                continue
            decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
            ref = deserialize_message(message.data, types[topic])
            diffs = same_message(ref, decoded)
            if diffs:
                problems.append(f"{topic}: message {k} decodes differently: {'; '.join(diffs[:3])}")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gravsnake_control.ros.recorder",
                                 description="Print the topics, types and message counts of an MCAP file.")
    ap.add_argument("file", type=Path)
    a = ap.parse_args(argv)
    try:
        topics = summary(a.file)
    except (OSError, RecorderError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    width = max((len(t) for t in topics), default=5)
    for topic, (typ, n) in sorted(topics.items()):
        print(f"{topic:<{width}}  {typ:<40} {n:>8}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

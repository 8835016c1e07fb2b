"""CDR bytes in and out on the controller's 500 Hz path: joint_states read, setpoints written.

Pure Python, no rclpy. The controller subscribes ``/joint_states`` with ``raw=True`` and reads
the serialized message here (:meth:`JointStateReader.read_cdr`, :func:`parse_joint_state`): the
stamp, the positions and the velocities, with the names kept as bytes (decoded only when they
change). rclpy's own path
builds a Python ``JointState`` (its header, a ``str`` per name, three arrays) for every
message: some 35 us a message against 4 us here. It publishes its setpoints as bytes too
(:class:`StampedTemplate`): the message serialized once by rclpy, then only its stamp and
float64 fields rewritten, some 20 us a publish less than rclpy's conversion.

The layout is plain little-endian CDR (XCDR1 ``CDR_LE``, what ROS 2 writers send on
little-endian machines): a 4-byte encapsulation header, then ``int32 sec, uint32 nanosec``, the ``frame_id`` string, the names
(``uint32`` count, then each as ``uint32`` length with its NUL, then the bytes), and the
position, velocity and effort sequences (``uint32`` count, the doubles at 8-byte alignment);
alignment counts from the end of the encapsulation header. Any other encapsulation (big-endian,
XCDR2) raises ``ValueError``: the caller asks :func:`is_cdr_le` first and gives those to rclpy's
deserializer.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

_HEADER = 4                                     # the encapsulation header
_FRAME = _HEADER + 8                            # frame_id (its length), after the stamp
_CDR_LE = b"\x00\x01"
_u32 = struct.Struct("<I").unpack_from
_stamp = struct.Struct("<iI").unpack_from


def is_cdr_le(raw: bytes) -> bool:
    """True if ``raw`` is little-endian plain CDR, the encoding :func:`parse_joint_state` reads."""
    return raw[:2] == _CDR_LE


def _align(offset: int, n: int) -> int:
    return _HEADER + ((offset - _HEADER + n - 1) & ~(n - 1))


def parse_joint_state(raw: bytes) -> tuple[int, bytes, tuple, tuple]:
    """The fields of a serialized JointState the controller reads.

    Parameters
    ----------
    raw : bytes
        The message as a ``raw=True`` subscription delivers it.

    Returns
    -------
    stamp : int
        The header's stamp, ns.
    names : bytes
        The name sequence as serialized: equal bytes, equal names (:func:`decode_names`; the
        padding between the strings, which a writer may fill with anything, is part of them).
    position, velocity : tuple of float
        As sent (rad, rad/s); empty when the message has none.

    Raises
    ------
    ValueError
        An encapsulation other than CDR_LE, or bytes that end before the message does.
    """
    if not is_cdr_le(raw):
        raise ValueError(f"not little-endian CDR (encapsulation {raw[:2].hex()})")
    u32 = _u32
    try:
        sec, nanosec = _stamp(raw, _HEADER)
        o = _HEADER + 12 + u32(raw, _HEADER + 8)[0]              # past frame_id
        o = _align(o, 4)
        names_at = o
        count = u32(raw, o)[0]
        o += 4
        for _ in range(count):
            o = _align(o, 4)
            o += 4 + u32(raw, o)[0]
        names = raw[names_at:o]
        arrays = []
        for _ in range(2):                                        # position, velocity
            o = _align(o, 4)
            m = u32(raw, o)[0]
            o += 4
            if m:
                o = _align(o, 8)
                arrays.append(struct.unpack_from(f"<{m}d", raw, o))
                o += 8 * m
            else:
                arrays.append(())
    except struct.error as err:
        raise ValueError(f"a JointState cut short ({len(raw)} bytes): {err}") from None
    return sec * 1_000_000_000 + nanosec, names, arrays[0], arrays[1]


def decode_names(names: bytes) -> list[str]:
    """The joint names in :func:`parse_joint_state`'s ``names``: as rclpy reads them, each up
    to its first NUL, bytes that are not UTF-8 replaced."""
    out, o = [], 4                       # the section starts 4-aligned, with the count
    for _ in range(_u32(names, 0)[0]):
        o = (o + 3) & ~3
        n = _u32(names, o)[0]
        out.append(names[o + 4:o + 4 + n].split(b"\x00", 1)[0].decode("utf-8", "replace"))
        o += 4 + n
    return out


class JointStateReader:
    """joint_states samples into the description's order.

    ``read`` takes a sample's names (the bytes of :func:`parse_joint_state`, or a list of str),
    positions and velocities; the names are matched once, decoded again only when their bytes
    change and matched again only when the names do.
    After a ``read`` that returns True, ``positions`` and ``velocities`` hold every joint of the
    description (a joint the message lacks keeps its last value; velocities 0 when the message
    sends none) and ``azimuth`` the azimuth's (position, velocity), or None when the message
    does not carry it.
    """

    def __init__(self, joint_names, azimuth_joint: str):
        self.joint_names, self.azimuth_joint = list(joint_names), azimuth_joint
        self.positions = [float("nan")] * len(self.joint_names)
        self.velocities = [0.0] * len(self.joint_names)
        self.azimuth: tuple[float, float] | None = None
        self.missing: list[str] = []            # the description's joints the names lack
        self._names = self._map = self._decoded = None
        self._az = -1
        self._layout = None                     # read_cdr's: (bytes _FRAME..end, end, unpack, m, has_vel, names)

    def read_cdr(self, raw: bytes) -> int | None:
        """A serialized JointState (CDR_LE, :func:`is_cdr_le`) read as :meth:`read` reads its
        fields: its stamp (ns) when ``read`` returns True, else None. Raises ValueError as
        :func:`parse_joint_state` does.

        The layout of the last message is kept: a message with the same bytes from its
        frame_id to its names' end (so the same offsets) and the same array counts is read with
        one precompiled unpack, a fraction of the field-by-field parse (the 500 Hz path)."""
        lay = self._layout
        if lay is not None:
            key, end, unpack, m, has_vel, names = lay
            if raw[_FRAME:end] == key:
                try:
                    vals = unpack(raw, end)
                except struct.error:
                    vals = None             # cut short: the parse says so
                if vals is not None and vals[0] == m and vals[m + 1] == (m if has_vel else 0):
                    sec, nanosec = _stamp(raw, _HEADER)
                    ok = self.read(names, vals[1:m + 1], vals[m + 2:])
                    return sec * 1_000_000_000 + nanosec if ok else None
        stamp, names, pos, vel = parse_joint_state(raw)
        self._layout = _layout_of(raw, names, len(pos), len(vel))
        return stamp if self.read(names, pos, vel) else None

    def read_message(self, raw: bytes, log: Callable[..., None]) -> int | None:
        """A joint_states message as a raw subscription hands it over: CDR_LE bytes by
        :meth:`read_cdr`, another encoding by rclpy's deserializer. Its stamp (ns), or None when
        it cannot be read or lacks a joint of the description (said through ``log``, throttled;
        the last sample read stands)."""
        try:
            if is_cdr_le(raw):
                return self._said(self.read_cdr(raw), log)     # one unpack while the layout stays
            from rclpy.serialization import deserialize_message
            from sensor_msgs.msg import JointState
            msg = deserialize_message(raw, JointState)
            ok = self.read(list(msg.name), msg.position, msg.velocity)
            return self._said(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec if ok else None, log)
        except Exception as e:  # noqa: BLE001 - dropped, as DDS drops a sample it cannot read
            log(f"joint_states sample unreadable ({e}); ignoring it", throttle_duration_sec=2.0)
            return None

    def _said(self, stamp: int | None, log: Callable[..., None]) -> int | None:
        if stamp is None and self.missing:
            log(f"joint_states lacks {self.missing}; ignoring it", throttle_duration_sec=2.0)
        return stamp

    def read(self, names, position, velocity) -> bool:
        """True when the sample names every joint of the description, a position for each name."""
        if names != self._names:
            self._match(names)
        m = self._map
        if m is None or len(position) != len(m):
            return False
        has_vel = len(velocity) == len(m)
        pos, vel = self.positions, self.velocities
        for k, i in enumerate(m):
            if i >= 0:
                pos[i] = position[k]
                vel[i] = velocity[k] if has_vel else 0.0
        a = self._az
        self.azimuth = (position[a], velocity[a] if has_vel else 0.0) if a >= 0 else None
        return True

    def _match(self, names) -> None:
        self._names = names
        names = decode_names(names) if isinstance(names, bytes) else list(names)
        if names == self._decoded:          # the same names, other bytes (padding)
            return
        self._decoded = names
        index = {n: i for i, n in enumerate(self.joint_names)}
        self.missing = [n for n in self.joint_names if n not in names]
        self._map = None if self.missing else [index.get(n, -1) for n in names]
        self._az = names.index(self.azimuth_joint) if self.azimuth_joint in names else -1


def _layout_of(raw: bytes, names: bytes, m: int, mv: int):
    """The layout :meth:`JointStateReader.read_cdr` keeps of ``raw`` (parsed: ``names``, ``m``
    positions, ``mv`` velocities), or None when it has no fixed one (velocities neither empty
    nor one per position)."""
    if mv not in (0, m):
        return None
    end = _align(_HEADER + 12 + _u32(raw, _HEADER + 8)[0], 4) + len(names)   # past frame_id, the names
    fmt, o = "<", end
    for n in (m, mv):                                    # position, velocity: count, doubles
        a = _align(o, 4)
        fmt += "x" * (a - o) + "I"
        o = a + 4
        if n:
            a = _align(o, 8)
            fmt += "x" * (a - o) + f"{n}d"
            o = a + 8 * n
    return raw[_FRAME:end], end, struct.Struct(fmt).unpack_from, m, mv == m, names


class LatestJointStates:
    """The newest joint_states sample's bytes, read only when asked (:meth:`read`): a reader
    that looks at a few samples of a 500 Hz stream pays for those.

    Attributes
    ----------
    raw : bytes or None
        The newest sample as it came (a raw subscription's message).
    reader : JointStateReader
        Holds the last sample read, in the description's order.
    positions, velocities : dict
        Every joint's angle (rad) and rate (rad/s) in the last readable sample, the azimuth's too
        when it carries one; empty before one.
    """

    def __init__(self, desc, log: Callable[..., None]):
        self.reader = JointStateReader(desc.joint_names, desc.azimuth.joint)
        self.raw: bytes | None = None
        self.positions: dict[str, float] = {}
        self.velocities: dict[str, float] = {}
        self._log = log
        self._read: bytes | None = None       # the bytes positions are from

    def read(self) -> int | None:
        """Read the newest sample if it is not read yet: its stamp (ns), or None when there is none
        new, it cannot be read or it lacks a joint of the description (logged; the last stands)."""
        raw, js = self.raw, self.reader
        if raw is None or raw is self._read:
            return None
        self._read = raw
        stamp = js.read_message(raw, self._log)
        if stamp is None:
            return None
        self.positions = dict(zip(js.joint_names, js.positions))
        self.velocities = dict(zip(js.joint_names, js.velocities))
        if js.azimuth is not None:
            self.positions[js.azimuth_joint], self.velocities[js.azimuth_joint] = js.azimuth
        return stamp


class StampedTemplate:
    """A serialized message whose header stamp and named float64 fields are rewritten in place.

    ``serialize`` is rclpy's ``serialize_message``; ``msg`` a message whose first field is a
    ``std_msgs/Header``, every other field as it is to be sent (``msg`` is left with marker
    values in ``fields`` and the stamp). The offsets of the stamp and of
    ``fields`` are found by serializing ``msg`` with marker values and looking for them, each
    exactly once, and checked by reading a rendering back with ``deserialize``.

    Raises
    ------
    ValueError
        If a field's offset cannot be found unambiguously, or the check fails.
    """

    _MARKS = (0.7312587913347652, -0.8813735870195430, 0.5772156649015329, -0.6931471805599453)

    def __init__(self, serialize, deserialize, msg, fields=()):
        fields = list(fields)
        if not hasattr(msg, "header"):
            raise ValueError(f"{type(msg).__name__}: no std_msgs/Header to stamp")
        if len(fields) > len(self._MARKS):
            raise ValueError(f"at most {len(self._MARKS)} float64 fields, not {len(fields)}")
        for f, mark in zip(fields, self._MARKS):
            setattr(msg, f, mark)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 0x5A3C1E2D, 0x1B2C3D4E
        raw = serialize(msg)
        if raw[:2] != _CDR_LE or _stamp(raw, _HEADER) != (0x5A3C1E2D, 0x1B2C3D4E):
            raise ValueError(f"{type(msg).__name__}: no little-endian stamp at the start")
        self.offsets = []
        for f, mark in zip(fields, self._MARKS):
            b = struct.pack("<d", mark)
            at = raw.find(b)
            if at < 0 or raw.find(b, at + 1) >= 0:
                raise ValueError(f"{type(msg).__name__}.{f}: not found once in its serialized form")
            self.offsets.append(at)
        self._buf = bytearray(raw)
        self._fields = fields
        back = deserialize(self.render(1_234_567_890_123, *[float(i + 1) for i in range(len(fields))]), type(msg))
        if (back.header.stamp.sec, back.header.stamp.nanosec) != (1234, 567_890_123) or \
                [getattr(back, f) for f in fields] != [float(i + 1) for i in range(len(fields))]:
            raise ValueError(f"{type(msg).__name__}: a rendering does not read back")

    def render(self, stamp: int, *values: float) -> bytes:
        """The message stamped ``stamp`` (ns, >= 0) with ``values`` in the fields, in order."""
        if len(values) != len(self.offsets):
            raise ValueError(f"{len(values)} values for the {len(self.offsets)} fields {self._fields}")
        buf = self._buf
        _pack_stamp(buf, _HEADER, *divmod(stamp, 1_000_000_000))
        for at, v in zip(self.offsets, values):
            _pack_double(buf, at, v)
        return bytes(buf)


_pack_stamp = struct.Struct("<iI").pack_into
_pack_double = struct.Struct("<d").pack_into

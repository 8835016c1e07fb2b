"""The controller's joint_states reader (gravsnake_control.ros.cdr): against rclpy's own
serializer, on the bytes a writer sends, and through the real controller, fallback included."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings, strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from gravsnake_control.ros.cdr import JointStateReader, LatestJointStates, decode_names, parse_joint_state
from gravsnake_control.robot.description import load_description
from gravsnake_control.ros.ros_util import JOINT_STATES, JOINT_STATES_WRITER_QOS
from gravsnake_interfaces.msg import TiltSetpoint

from rostools import Client, NodeProcess, wait_until

NAMES = st.lists(st.text(st.characters(blacklist_characters="\x00", codec="utf-8"), max_size=12), max_size=6)
FLOATS = st.floats(allow_nan=True, allow_infinity=True)


def joint_state(names, position, velocity, effort=(), frame_id="", sec=0, nanosec=0) -> JointState:
    m = JointState(name=list(names), position=list(position), velocity=list(velocity), effort=list(effort))
    m.header.frame_id, m.header.stamp.sec, m.header.stamp.nanosec = frame_id, sec, nanosec
    return m


def encode(m: JointState, order: str = ">", pad: bytes = b"\x00", names: list[bytes] | None = None) -> bytes:
    """``m`` as plain CDR by hand, in byte ``order`` ('>': CDR_BE, what a big-endian writer sends;
    rclpy writes the machine's order), with ``pad`` in every padding byte, and the names as
    raw ``names`` bytes if given (not UTF-8, say)."""
    out = bytearray(b"\x00\x00\x00\x00" if order == ">" else b"\x00\x01\x00\x00")

    def align(n):
        out.extend(pad * (-(len(out) - 4) % n))

    def string(b: bytes):
        align(4)
        out.extend(struct.pack(order + "I", len(b) + 1) + b + b"\x00")

    out.extend(struct.pack(order + "iI", m.header.stamp.sec, m.header.stamp.nanosec))
    string(m.header.frame_id.encode())
    names = names if names is not None else [n.encode() for n in m.name]
    align(4)
    out.extend(struct.pack(order + "I", len(names)))
    for n in names:
        string(n)
    for arr in (m.position, m.velocity, m.effort):
        align(4)
        out.extend(struct.pack(order + "I", len(arr)))
        if len(arr):
            align(8)
            out.extend(struct.pack(f"{order}{len(arr)}d", *arr))
    return bytes(out)


def big_endian(m: JointState) -> bytes:
    return encode(m, ">")


def same(a, b) -> bool:
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


@settings(max_examples=300, deadline=None)
@given(names=NAMES, data=st.data(), frame_id=st.text(max_size=20).filter(lambda s: "\x00" not in s),
       sec=st.integers(-2**31, 2**31 - 1), nanosec=st.integers(0, 999_999_999))
def test_parse_agrees_with_rclpy(names, data, frame_id, sec, nanosec):
    n = len(names)
    pos = data.draw(st.lists(FLOATS, min_size=n, max_size=n))
    vel = data.draw(st.lists(FLOATS, min_size=0, max_size=n).map(lambda v: v if len(v) == n else []))
    eff = data.draw(st.lists(FLOATS, max_size=n))
    raw = serialize_message(joint_state(names, pos, vel, eff, frame_id, sec, nanosec))
    stamp, key, p, v = parse_joint_state(raw)
    assert stamp == sec * 1_000_000_000 + nanosec
    assert decode_names(key) == names
    assert same(p, pos) and same(v, vel)


def test_other_encodings_and_short_bytes_are_refused_by_name():
    m = joint_state(["joint_1", "joint_2"], [0.1, 0.2], [0.0, 0.3], frame_id="base", sec=5, nanosec=7)
    be = big_endian(m)
    back = deserialize_message(be, JointState)      # the hand-made bytes are what rclpy reads
    assert list(back.name) == ["joint_1", "joint_2"] and list(back.position) == [0.1, 0.2]
    with pytest.raises(ValueError, match="not little-endian CDR"):
        parse_joint_state(be)
    with pytest.raises(ValueError, match="not little-endian CDR"):
        parse_joint_state(b"\x00\x07\x00\x00" + serialize_message(m)[4:])     # XCDR2
    raw = encode(m, "<")       # stamp 4-12, frame_id 12-21, names 24-52, position 56-76, velocity 80-100
    for cut in (3, 10, 30, 70, 92):
        with pytest.raises(ValueError, match="cut short"):
            parse_joint_state(raw[:cut])


def test_names_as_rclpy_reads_them_whatever_the_padding():
    m = joint_state(["a", "joint_22", "xyz"], [1.0, 2.0, 3.0], [], frame_id="q")
    r = JointStateReader(["xyz", "a", "joint_22"], "azimuth")
    for k, pad in enumerate((b"\x00", b"\xaa", b"\x17")):     # what a writer leaves in the padding
        _, key, p, v = parse_joint_state(encode(m, "<", pad))
        assert decode_names(key) == ["a", "joint_22", "xyz"]
        assert r.read(key, [x + k for x in p], v) and r.positions == [3.0 + k, 1.0 + k, 2.0 + k]
    odd = [b"j\xff1", b"cut\x00here", "é".encode()]      # not UTF-8; a NUL inside; UTF-8
    raw = encode(m, "<", names=odd)
    assert decode_names(parse_joint_state(raw)[1]) == list(deserialize_message(raw, JointState).name)


def test_reader_maps_names_into_the_description_order():
    r = JointStateReader(["joint_1", "joint_2", "joint_3"], "azimuth")
    ok = r.read(["azimuth", "joint_3", "joint_1", "extra", "joint_2"], [9.0, 3.0, 1.0, 7.0, 2.0],
                [0.9, 0.3, 0.1, 0.7, 0.2])
    assert ok and r.positions == [1.0, 2.0, 3.0] and r.velocities == [0.1, 0.2, 0.3] and r.azimuth == (9.0, 0.9)
    _, key, p, _ = parse_joint_state(serialize_message(joint_state(["joint_2", "joint_1", "joint_3"], [5, 4, 6], [])))
    assert r.read(key, p, ()) and r.positions == [4.0, 5.0, 6.0] and r.velocities == [0.0] * 3
    assert r.azimuth is None                                  # this message has none
    assert not r.read(["joint_1", "joint_3"], [1.0, 3.0], [])
    assert r.missing == ["joint_2"] and r.positions == [4.0, 5.0, 6.0]     # nothing taken
    assert not r.read(["joint_1", "joint_2", "joint_3"], [1.0, 2.0], [])  # a position short
    assert r.missing == []


def test_latest_joint_states_reads_the_newest_bytes_when_asked():
    """The sequencer's reader: nothing is read until asked, then the newest sample only, the
    azimuth with the joints; a sample it cannot use is logged and the last one stands."""
    desc = load_description("prototype")
    said = []
    latest = LatestJointStates(desc, lambda text, **kw: said.append(text))
    assert latest.read() is None and latest.positions == {}
    names = desc.joint_names + [desc.azimuth.joint]
    for k in range(3):
        latest.raw = serialize_message(joint_state(names, [0.1 * k, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0, 4.0],
                                                   sec=k, nanosec=5))
    assert latest.read() == 2_000_000_005
    assert latest.positions == dict(zip(names, [0.2, 0.2, 0.3, 0.4]))
    assert latest.velocities[desc.azimuth.joint] == 4.0
    assert latest.read() is None                     # the same bytes: not read again
    latest.raw = serialize_message(joint_state(desc.joint_names[:2], [9.0, 9.0], []))
    assert latest.read() is None and "lacks ['joint_3']" in said[-1]
    latest.raw = b"\x00\x01\x00"
    assert latest.read() is None and "unreadable" in said[-1]
    assert latest.positions["joint_1"] == 0.2        # the last readable sample stands


@settings(max_examples=200, deadline=None)
@given(stream=st.lists(st.tuples(st.sampled_from([("joint_1", "joint_2", "azimuth"), ("azimuth", "joint_2", "joint_1"),
                                                  ("joint_1", "joint_2"), ("joint_1", "joint_2", "azimuth", "x")]),
                                 st.sampled_from(["", "base"]), st.booleans(), st.integers(0, 3),
                                 st.integers(0, 2**31 - 1), st.data()), min_size=1, max_size=12))
def test_read_cdr_reads_as_parse_and_read_through_layout_changes(stream):
    """The kept layout (read_cdr's one unpack) reads each message of a stream as the parse and
    read do, whatever changes between messages: names, their order, frame_id, the velocities,
    the effort, bytes cut short."""
    fast, slow = JointStateReader(["joint_1", "joint_2"], "azimuth"), JointStateReader(["joint_1", "joint_2"], "azimuth")
    for names, frame_id, has_vel, n_eff, sec, data in stream:
        n = len(names)
        pos = data.draw(st.lists(FLOATS, min_size=n, max_size=n))
        vel = data.draw(st.lists(FLOATS, min_size=n, max_size=n)) if has_vel else []
        raw = serialize_message(joint_state(names, pos, vel, [0.5] * n_eff, frame_id, sec, 123))
        if data.draw(st.booleans()):
            raw = raw[:data.draw(st.integers(0, len(raw)))]
        try:
            stamp, key, p, v = parse_joint_state(raw)
        except ValueError as e:
            with pytest.raises(ValueError, match=str(e).split(" (")[0]):
                fast.read_cdr(raw)
            continue
        expected = stamp if slow.read(key, p, v) else None
        assert fast.read_cdr(raw) == expected
        assert same(fast.positions, slow.positions) and same(fast.velocities, slow.velocities)
        assert fast.missing == slow.missing
        assert (fast.azimuth is None) == (slow.azimuth is None)
        assert fast.azimuth is None or same(fast.azimuth, slow.azimuth)


@pytest.mark.ros
def test_the_controller_reads_both_byte_orders(tmp_path):
    """The real controller answers a little-endian sample (its own reader) and a big-endian one
    (rclpy's deserializer), and drops a sample cut short with an error: under use_sim_time each
    answer carries the sample's stamp."""
    desc = load_description("prototype")
    names = list(desc.joint_names) + ([desc.azimuth.joint] if desc.azimuth.joint not in desc.joint_names else [])
    c = Client("test_cdr", use_sim_time=True)
    ctl = None
    try:
        c.record(TiltSetpoint, "/tilt/setpoint")
        pub = c._create(lambda: c.node.create_publisher(JointState, JOINT_STATES, JOINT_STATES_WRITER_QOS))
        ctl = NodeProcess("controller", {"use_sim_time": True}, log_dir=tmp_path)
        wait_until(lambda: pub.get_subscription_count() > 0, 30, "the controller on /joint_states")

        def answered(sec: int, encode) -> None:
            m = joint_state(names, [0.0] + [0.5] * (len(names) - 1), [0.0] * len(names), sec=sec)

            def got():
                pub.publish(encode(m))          # again until answered: discovery of the reply path
                return any(t.header.stamp.sec == sec for t in c.messages("/tilt/setpoint"))
            wait_until(got, 20, f"the answer to the sample stamped {sec} s", poll=0.1)

        answered(100, serialize_message)
        answered(200, big_endian)
        pub.publish(serialize_message(joint_state(names, [0.0] * len(names), [], sec=250))[:40])   # cut short
        wait_until(lambda: "joint_states sample unreadable" in ctl.output(), 20, "the bad sample reported")
        answered(300, serialize_message)         # and the next one answered
        assert "Traceback" not in ctl.output() and "lacks" not in ctl.output()
        assert not any(t.header.stamp.sec == 250 for t in c.messages("/tilt/setpoint"))
    finally:
        if ctl is not None:
            assert ctl.stop() == 0, ctl.output()[-2000:]
        c.close()


def test_setpoint_templates_render_what_rclpy_reads():
    from gravsnake_interfaces.msg import AzimuthSetpoint, Brakes
    from gravsnake_control.ros.cdr import StampedTemplate
    tilt = StampedTemplate(serialize_message, deserialize_message, TiltSetpoint(), ("position", "velocity", "acceleration"))
    for stamp, values in ((0, (0.0, 0.0, 0.0)), (1_798_052_278_193_537_455, (0.026, -1e-3, math.nan)),
                          (2_000_000, (-math.inf, 5e-324, 1.5))):
        m = deserialize_message(tilt.render(stamp, *values), TiltSetpoint)
        assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == stamp
        assert same([m.position, m.velocity, m.acceleration], values)
    az = StampedTemplate(serialize_message, deserialize_message, AzimuthSetpoint(hold=True), ("position", "velocity"))
    m = deserialize_message(az.render(3_000_000_001, 0.5, -0.25), AzimuthSetpoint)
    assert m.hold and (m.position, m.velocity, m.acceleration) == (0.5, -0.25, 0.0) and m.header.stamp.sec == 3
    b = StampedTemplate(serialize_message, deserialize_message, Brakes(name=["joint_2", "joint_3"], engaged=[True, False]))
    m = deserialize_message(b.render(7), Brakes)
    assert list(m.name) == ["joint_2", "joint_3"] and list(m.engaged) == [True, False] and m.header.stamp.nanosec == 7
    from gravsnake_interfaces.msg import Outcome
    with pytest.raises(ValueError, match="Outcome: no std_msgs/Header"):
        StampedTemplate(serialize_message, deserialize_message, Outcome(), ())
    with pytest.raises(ValueError, match=r"TiltSetpoint.position: not found once"):
        StampedTemplate(serialize_message, deserialize_message, TiltSetpoint(), ("position", "position"))
    with pytest.raises(ValueError, match=r"2 values for the 3 fields"):
        tilt.render(0, 1.0, 2.0)

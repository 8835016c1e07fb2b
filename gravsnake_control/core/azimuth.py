"""The azimuth turn's setpoint profile: a speed- and acceleration-limited ramp, and its stop.

Pure Python (no rclpy). The controller (:mod:`gravsnake_control.core.controller`) streams the
profile's (position, velocity, acceleration) to the azimuth drive at every command it sends; the
interlocks that admit and stop a turn are the controller's (``Controller.check_azimuth``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Piece:
    """``p(t) = p + v (t - t0) + a (t - t0)^2 / 2`` from ``t0`` (s from the profile's start)."""

    t0: float
    p: float
    v: float
    a: float


class Profile:
    """A setpoint made of constant-acceleration pieces; after the last piece's ``end`` it holds.

    Parameters
    ----------
    pieces : list of Piece
        In time order, the first at ``t0 = 0``.
    end : float
        Duration, s; from then on the setpoint is ``final`` at rest.
    """

    def __init__(self, pieces: list[Piece], end: float):
        self.pieces, self.end = pieces, end
        last = pieces[-1]
        dt = end - last.t0
        self.final = last.p + last.v * dt + 0.5 * last.a * dt * dt

    def at(self, t: float) -> tuple[float, float, float]:
        """Position (rad), velocity (rad/s), acceleration (rad/s^2) at ``t`` s from the start."""
        if t >= self.end:
            return self.final, 0.0, 0.0
        t = max(t, 0.0)
        piece = self.pieces[0]
        for nxt in self.pieces[1:]:
            if nxt.t0 > t:
                break
            piece = nxt
        dt = t - piece.t0
        return piece.p + piece.v * dt + 0.5 * piece.a * dt * dt, piece.v + piece.a * dt, piece.a


def ramp(start: float, target: float, speed: float, accel: float) -> Profile:
    """From rest at ``start`` to rest at ``target``: accelerate at ``accel``, cruise at ``speed``
    (if the distance leaves room for it), decelerate at ``accel``.

    Parameters
    ----------
    start, target : float
        rad.
    speed, accel : float
        Largest speed (rad/s) and acceleration (rad/s^2), both > 0.
    """
    if not (speed > 0 and accel > 0 and math.isfinite(speed) and math.isfinite(accel)):
        raise ValueError(f"speed {speed} and accel {accel} must be finite and > 0")
    d = target - start
    s = math.copysign(1.0, d)
    dist = abs(d)
    if dist == 0.0:
        return Profile([Piece(0.0, start, 0.0, 0.0)], 0.0)
    ta = speed / accel
    if dist < speed * ta:               # no room to reach the speed: a triangle
        ta = math.sqrt(dist / accel)
        tc = 0.0
    else:
        tc = (dist - speed * ta) / speed
    vp = accel * ta
    p1 = start + s * 0.5 * accel * ta * ta
    p2 = p1 + s * vp * tc
    pieces = [Piece(0.0, start, 0.0, s * accel)]
    if tc > 0:
        pieces.append(Piece(ta, p1, s * vp, 0.0))
    pieces.append(Piece(ta + tc, p2, s * vp, -s * accel))
    profile = Profile(pieces, 2 * ta + tc)
    profile.final = target            # exactly (the pieces' sum rounds)
    return profile


def stop(position: float, velocity: float, accel: float) -> Profile:
    """From ``position`` at ``velocity`` to rest as soon as ``accel`` allows; holds there."""
    a = -math.copysign(accel, velocity)
    return Profile([Piece(0.0, position, velocity, a)], abs(velocity) / accel)

"""What the controller's commands go out with: the answer of a joint_states sample, and the
timer's repeat.

Pure Python (no rclpy). A lock-stepped simulator waits for the answer of every sample, so
under it every sample gets all three commands (tilt, brakes, azimuth). In real time the
publishes are most of the node's CPU: :class:`CommandSchedule` sends what a sample needs, and
all three at the command rate. The drive follows a tilt setpoint along its rate and
acceleration for ``servo.setpoint_horizon`` (docs/interfaces.md), so a tilt that this
extrapolation of the last one sent (:meth:`Servo.follow`) meets within :data:`TILT_TOLERANCE`
does not go out again.
"""

from __future__ import annotations

from gravsnake_control.robot.description import Servo

ALL = (True, True, True)   # what a sample sends with every command
# rad, rad/s: a 1600th of an encoder count, and the rate that moves it that far in 10 ms
TILT_TOLERANCE = (1e-6, 1e-4)


class CommandSchedule:
    """When commands go out, on the node's clock (ns).

    Parameters
    ----------
    command_rate : float
        Hz: all three commands go out together at least this often, and the timer repeats them
        after a period without a sample (the drive and the fail-safe brakes treat silence as
        loss of command).
    servo : Servo
        The tilt drive: it follows a setpoint (:meth:`~gravsnake_control.robot.description.Servo.follow`)
        for its ``setpoint_horizon``, and the tilt goes out again within 0.8 of that.
    """

    def __init__(self, command_rate: float, servo: Servo):
        self._servo = servo
        self._period_ns = int(0.95e9 / command_rate)   # tick jitter
        self._tilt_gap_ns = min(self._period_ns, int(0.8e9 * servo.setpoint_horizon))
        self._last_ns: int | None = None    # the last sample or repeat
        self._sent: list | None = None      # the tilt, brakes and azimuth last sent
        self._tilt_ns = 0                   # the stamp of the tilt last sent
        self._all_sent_ns: int | None = None  # when all three last went out
        self.say_now = False                # a fault's commands go out with the next tick

    def answer(self, parts: tuple, stamp: int, now: int, every_sample: bool, turning: bool):
        """What the sample stamped ``stamp``, taken at ``now``, sends of its commands ``parts``
        (tilt, brakes, azimuth): a (tilt, brakes, azimuth) tuple of flags, or None.
        ``every_sample``: all three. Else the tilt when the last one sent, extrapolated to
        ``stamp`` as the drive does, misses it by more than :data:`TILT_TOLERANCE` or is 0.8 of
        the setpoint horizon old, the azimuth while ``turning``, the brakes when they changed, and
        all three once a period has passed since they last went out together."""
        self._last_ns = now
        last = self._sent
        if every_sample or last is None or now - self._all_sent_ns >= self._period_ns:
            self._sent, self._all_sent_ns, self._tilt_ns = list(parts), now, stamp
            return ALL
        tilt, brakes, azimuth = parts
        age = stamp - self._tilt_ns
        if age >= self._tilt_gap_ns:
            tilt_due = True
        else:
            p, v, _ = self._servo.follow(last[0], age * 1e-9)
            tilt_due = abs(p - tilt[0]) > TILT_TOLERANCE[0] or abs(v - tilt[1]) > TILT_TOLERANCE[1]
        send = (tilt_due, brakes != last[1], turning or azimuth != last[2])
        if not (send[0] or send[1] or send[2]):
            return None
        if send[0]:
            self._tilt_ns = stamp
        for i in range(3):
            if send[i]:
                last[i] = parts[i]
        return send

    def repeat_due(self, now: int) -> bool:
        """The timer sends the commands now: a fault asked for it (:attr:`say_now`), or a period
        passed without a sample or a repeat."""
        return self.say_now or self._last_ns is None or now - self._last_ns >= self._period_ns

    def whole(self, c, now: int) -> None:
        """The commands ``c`` go out whole, at ``now``."""
        self._sent, self._all_sent_ns, self._last_ns = [c.tilt, c.brakes, c.azimuth], now, now
        self._tilt_ns = c.stamp

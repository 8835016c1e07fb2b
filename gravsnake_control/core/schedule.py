"""What the controller's commands go out with: the answer of a joint_states sample, and the
timer's repeat.

Pure Python (no rclpy). A lock-stepped simulator waits for the answer of every sample, so
under it every sample gets all three commands (tilt, brakes, azimuth). In real time three
publishes a sample are most of the node's CPU: :class:`CommandSchedule` sends what a sample
needs, and all three at the command rate.
"""

from __future__ import annotations

ALL = (True, True, True)   # what a sample sends with every command
GOAL_ANSWER_LINGER = 1.0   # s (node clock) after a goal that every sample still gets the tilt: an
                           # identification records each sample with its setpoint until it has the result


class CommandSchedule:
    """When commands go out, on the node's clock (ns).

    Parameters
    ----------
    command_rate : float
        Hz: all three commands go out together at least this often, and the timer repeats them
        after a period without a sample (the drive and the fail-safe brakes treat silence as
        loss of command).
    """

    def __init__(self, command_rate: float):
        self._period_ns = int(0.95e9 / command_rate)   # tick jitter
        self._last_ns: int | None = None    # the last sample or repeat
        self._sent: list | None = None      # the tilt, brakes and azimuth last sent
        self._all_sent_ns: int | None = None  # when all three last went out
        self._goal_seen_ns: int | None = None  # the last sample with a MoveLink goal accepted
        self.say_now = False                # a fault's commands go out with the next tick

    def answer(self, parts: tuple, now: int, every_sample: bool, goal: bool, turning: bool):
        """What a sample at ``now`` sends of its commands ``parts`` (tilt, brakes, azimuth): a
        (tilt, brakes, azimuth) tuple of flags, or None. ``every_sample``: all three. Else the
        tilt while a MoveLink ``goal`` is accepted and for ``GOAL_ANSWER_LINGER`` after, the
        azimuth while ``turning``, any command that changed, and all three once a period has
        passed since they last went out together."""
        self._last_ns = now
        last = self._sent
        if goal:
            self._goal_seen_ns = now
        if every_sample or last is None or now - self._all_sent_ns >= self._period_ns:
            self._sent, self._all_sent_ns = list(parts), now
            return ALL
        tilt, brakes, azimuth = parts
        lingers = self._goal_seen_ns is not None and now - self._goal_seen_ns <= GOAL_ANSWER_LINGER * 1e9
        send = (lingers or tilt != last[0], brakes != last[1], turning or azimuth != last[2])
        if not (send[0] or send[1] or send[2]):
            return None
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

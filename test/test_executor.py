"""ros_util.EventsExecutor: a coroutine waiting for a future runs again once the future is done,
not over and over meanwhile (rclpy 7.1's EventsExecutor re-posts it at once: a core spun)."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.task import Future

from gravsnake_control.ros.ros_util import EventsExecutor, awaited_future
from rostools import wait_until

pytestmark = pytest.mark.ros


class Counting(EventsExecutor):
    """Counts the steps of its coroutine tasks."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.steps = 0

    def _step(self, task) -> None:
        self.steps += 1
        super()._step(task)


def test_awaited_future_is_the_end_of_the_chain_of_awaits():
    fut = Future()

    async def inner():
        return await fut

    async def outer():
        return await inner()

    class Plain:            # not an rclpy Future: awaited_future does not know it
        def __await__(self):
            yield

    async def other():
        await Plain()

    for coro, expected in ((outer(), fut), (other(), None)):
        coro.send(None)
        assert awaited_future(coro) is expected
        coro.close()


def test_a_waiting_coroutine_runs_again_only_when_its_future_is_done():
    context = Context()
    rclpy.init(context=context)
    try:
        ex = Counting(context=context)
        node = Node("executor_test", context=context)
        ex.add_node(node)
        fut, ticks = Future(), []

        async def inner():
            return await fut

        async def goal():
            return 2 * await inner()

        def tick():         # done at the fifth tick, 50 ms on
            ticks.append(1)
            if len(ticks) == 5:
                fut.set_result(21)

        node.create_timer(0.01, tick)
        task = ex.create_task(goal)
        wait_until(lambda: ex.spin_once(timeout_sec=0.05) or task.done(), 10, "the coroutine's end")
        assert task.result() == 42
        assert len(ticks) >= 5 and ex.steps == 2      # its start, and once the future was done
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)

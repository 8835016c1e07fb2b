"""Goal admission off the controller's executor thread, in one worker process.

Pure Python (no rclpy). :func:`gravsnake_control.laws.move.admit` (the Lyapunov certificate,
auto_k's bisection of nominal simulations) and the precise law's ladder take 30 ms to 2 s; run
on the node's thread they would silence the commands (the drive's and the brakes' watchdogs
trip) and make joint_states look stale to the controller itself. :class:`AdmissionWorker` runs
them in a spawned process (forking a process with DDS threads is unsafe) that ends with its
parent, even when the parent is killed.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import signal
import threading
import time

from gravsnake_control.laws import move as mv
from gravsnake_control.laws import move_class
from gravsnake_control.laws.precise import PreciseLinkMove
from gravsnake_control.core.controller import AdmissionRequest
from gravsnake_control.errors import GoalRejected


def make_move(request: AdmissionRequest, **move_kwargs) -> mv.LinkMove:
    """Admit a goal (:func:`gravsnake_control.laws.move.admit`) and build the move of its law.

    ``move_kwargs`` go to the move's class (e.g. ``ramp_rate`` of the precise law).

    Raises
    ------
    GoalRejected
        If the goal must not start (not certified, over the tilt limit, ...).
    """
    spec = mv.admit(*request.args, **request.kwargs)
    cls = move_class(request.law)
    if issubclass(cls, PreciseLinkMove):
        move_kwargs.setdefault("resolution", request.resolution)
    return cls(spec, **move_kwargs)


def _admit_in_worker(request: AdmissionRequest) -> tuple:
    """The admission in the worker; the outcome as plain data (an exception with extra
    constructor arguments does not pickle back)."""
    try:
        return ("ok", make_move(request))
    except GoalRejected as e:
        return ("rejected", int(e.code), str(e))
    except Exception as e:  # noqa: BLE001 - reported as the goal's INTERNAL_ERROR
        return ("error", f"{type(e).__name__}: {e}")


def answer(out: tuple) -> mv.LinkMove:
    """The move of a worker's answer, or the GoalRejected / RuntimeError it stands for."""
    if out[0] == "rejected":
        raise GoalRejected(out[1], out[2])
    if out[0] == "error":
        raise RuntimeError(f"admission failed: {out[1]}")
    return out[1]


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the worker leaves shutting down to the node.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent()
    try:                      # admissions yield the CPU to the node's 1 kHz path
        os.nice(10)
    except OSError:
        pass
    from gravsnake_control.laws import lyapunov  # noqa: F401 - import (numpy) ahead of the first goal


def parent_death_signal(sig: int = signal.SIGTERM) -> None:
    """Have the kernel send ``sig`` to this process when its parent dies, even by SIGKILL
    (Linux's PR_SET_PDEATHSIG; elsewhere nothing). Also a ``preexec_fn`` for child processes."""
    try:
        import ctypes
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, sig)
    except (OSError, AttributeError):
        pass


def _exit_with_parent() -> None:
    """End this worker when the controller dies, even by SIGKILL (which runs no clean-up): the
    kernel's parent-death signal where there is one, and a watch on the parent's pid as well."""
    parent = os.getppid()
    parent_death_signal()

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True).start()


class AdmissionWorker:
    """One worker process for admissions; restarts itself when it breaks.

    ``submit`` returns a :class:`concurrent.futures.Future` of the worker's answer (pass it to
    :func:`answer`), or None when no worker can run: the caller then admits in its own thread
    with :func:`make_move`.
    """

    def __init__(self):
        self._pool = self._start()

    @staticmethod
    def _start() -> cf.ProcessPoolExecutor | None:
        try:
            pool = cf.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                          initializer=_worker_init)
            pool.submit(int)              # start it now, not at the first goal
            return pool
        except Exception:  # noqa: BLE001 - no worker: admission runs in the caller's thread
            return None

    def submit(self, request: AdmissionRequest) -> cf.Future | None:
        if self._pool is None:
            return None
        try:
            return self._pool.submit(_admit_in_worker, request)
        except (RuntimeError, cf.BrokenExecutor):      # the pool is gone: a new one next time
            self._pool = self._start()
            return None

    def collect(self, work: cf.Future) -> tuple:
        """The answer of a finished ``submit``; a broken worker's as an "error" answer, and a
        new worker for the next ``submit``."""
        try:
            return work.result()
        except Exception as e:  # noqa: BLE001 - a broken worker: the goal fails, cleanly
            self._pool = self._start()
            return ("error", f"{type(e).__name__}: {e}")

    def stop(self) -> None:
        """End the worker now (an admission in progress is abandoned) and join it.

        ``shutdown(wait=False)`` is not enough: CPython's exit hook then writes to the pool's
        closed wake-up pipe and prints an OSError traceback.
        """
        pool, self._pool = self._pool, None
        if pool is None:
            return
        for proc in list(getattr(pool, "_processes", {}).values()):   # no public way to stop it
            try:
                proc.terminate()
            except Exception:  # noqa: BLE001 - already gone
                pass
        try:
            pool.shutdown(wait=True, cancel_futures=True)
        except Exception:  # noqa: BLE001 - a broken pool is fine on the way out
            pass


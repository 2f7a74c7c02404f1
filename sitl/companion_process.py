"""The lockstep companion in a forked process of its own, beside the emulator.

On the vehicle the companion is another computer, joined to PX4 by MAVLink bytes alone; in a
lockstep run it is a child process joined to the emulator by those bytes (and by the detections
the simulated camera delivers on its schedule). The scheduler (sitl/lockstep.py) sends each
physics step's inputs to the child (``submit``: those of the steps between two control ticks go
together, with the tick) and, at a control tick, before the next step's physics, collects the
child's answer (``reply``): the packets the companion sent and a ``CompanionStatus`` for the
run's end check. The companion's packets reach the emulator one physics
step after they were sent in either mode (``Lockstep``), so the child works on step k while the
emulator computes step k + 1, and a seeded run gives the same MAVLink bytes, the same result and the
same flight log in process and out of it.

The child is forked after the core is built (it starts with a copy of the core, its random
generators and its open flight log, which from then on only the child writes); the parent's copy
of the core must not be used for the rest of the run. ``finish`` hands the child a payload for its
``on_end`` (e.g. the log's end event), which answers with the run's summary of the companion, and
stops the child. An exception in the child comes back as a RuntimeError at the next ``reply``.
"""

from __future__ import annotations

import multiprocessing
import time
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

# one input of a step, in the order the companion gets them: ("rx", packet bytes) or
# ("det", TagDetection)
Input = tuple[str, Any]
Status = Callable[[Any], Any]
OnEnd = Callable[[Any, Any], Any]


def apply_step(companion: Any, t_s: float, inputs: Sequence[Input], control: bool) -> list[bytes]:
    """A step of the companion up to its output: its inputs in order, then at a control tick the
    controller and every packet it has to send (those it queued since the last tick too: the
    lockstep companion's packets go out with its control ticks, so between two ticks the emulator
    need not wait for it); [] between ticks. ``plan_step`` follows, after the packets went out:
    a plan made at a step flies from the next control tick on, as an asyncio app's planner task,
    which runs beside the control loop, hands its trajectory over. The in-process scheduler and
    the child both call these two."""
    for kind, payload in inputs:
        if kind == "rx":
            companion.receive(payload, t_s)
        else:
            companion.on_detection(payload, t_s)
    if not control:
        return []
    companion.control_tick(t_s)
    return companion.drain()  # type: ignore[no-any-return]


def plan_step(companion: Any, t_s: float, plan: bool) -> None:
    """The rest of a step: the planner (mission policy, commands, trajectory) when due; what it
    sends goes out with the next step's packets."""
    if plan:
        companion.plan_tick(t_s)


def _serve(conn: Connection, companion: Any, status: Status, on_end: OnEnd) -> None:
    """The child: ("steps", [(t, inputs), ...], plan, control) in (the steps since the last
    control tick; plan and control belong to the last), and at a control tick (packets, status)
    out; ("end", payload) in, ("summary", on_end(companion, payload), CPU s) out, and the child is
    done."""
    while True:
        msg = conn.recv()
        try:
            if msg[0] == "steps":
                _, steps, plan, control = msg
                for t_s, inputs in steps[:-1]:
                    apply_step(companion, t_s, inputs, False)
                t_s, inputs = steps[-1]
                packets = apply_step(companion, t_s, inputs, control)
                if control:  # the answer goes before the planner runs: the emulator waits for it
                    conn.send(("ok", packets, status(companion)))
                plan_step(companion, t_s, plan)
            else:
                summary = on_end(companion, msg[1])
                conn.send(("summary", summary, time.process_time()))
                return
        except Exception as exc:
            conn.send(("error", f"companion process failed: {exc!r}\n{traceback.format_exc()}", None))
            return


class CompanionProcess:
    """A forked child running ``companion`` step by step for the lockstep scheduler.

    ``status(companion)`` is what each reply carries besides the packets (it must pickle);
    ``on_end(companion, payload)`` runs in the child at ``finish``."""

    def __init__(self, companion: Any, status: Status, on_end: OnEnd) -> None:
        if "fork" not in multiprocessing.get_all_start_methods():
            raise RuntimeError("the companion process needs the fork start method")
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(child, companion, status, on_end), name="deckland-companion", daemon=True
        )
        self._proc.start()
        child.close()
        self._outstanding = 0  # steps submitted and not yet replied to
        self._ended = False  # the child has answered "end" (or failed) and is exiting by itself
        self.cpu_s = float("nan")  # the child's CPU time, known after ``finish``
        self._closed = False

    @property
    def outstanding(self) -> int:
        return self._outstanding

    def submit(self, steps: list[tuple[float, list[Input]]], plan: bool, control: bool) -> None:
        """Queue steps for the child, (t_s, inputs) each (it may still be working on the ones
        before): the steps between two control ticks go together, with the tick (``control``) and
        its plan last; a control tick has an answer to collect with ``reply``."""
        self._conn.send(("steps", steps, plan, control))
        self._outstanding += bool(control)

    def _recv(self) -> tuple[str, Any, Any]:
        try:
            msg: tuple[str, Any, Any] = self._conn.recv()
        except EOFError as exc:
            raise RuntimeError(f"companion process exited (code {self._proc.exitcode})") from exc
        if msg[0] == "error":
            self._ended = True
            self.close()
            raise RuntimeError(msg[1])
        return msg

    def reply(self) -> tuple[list[bytes], Any]:
        """The oldest submitted control step's packets and status (blocks until the child has them)."""
        if self._outstanding == 0:
            raise RuntimeError("no companion step outstanding")
        self._outstanding -= 1
        _, packets, status = self._recv()
        return packets, status

    def finish(self, payload: Any) -> Any:
        """The replies still due are read and dropped (the run is over), then ``on_end`` runs in
        the child with ``payload``; returns its answer and stops the child."""
        while self._outstanding:
            self.reply()
        self._conn.send(("end", payload))
        _, summary, self.cpu_s = self._recv()
        self._ended = True
        self.close()
        return summary

    def close(self) -> None:
        """Stop the child: after ``finish`` it exits by itself; in a run that failed it is killed
        (its flight log keeps what it had written)."""
        if self._closed:
            return
        self._closed = True
        if self._ended:
            self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()

"""Commands to PX4 with acknowledgement, timeout and retry: a pure, time-driven sender.

``CommandSender`` does no IO: ``submit``, ``on_ack`` and ``tick`` take the time and leave the
COMMAND_LONGs to transmit in ``take_sends()``; ``AutopilotLink`` encodes and queues them.

Rules (MAVLink command protocol, as PX4 answers it):
- The first transmission has ``confirmation`` 0; after ``timeout_s`` without an answer it is sent
  again with confirmation 1, 2, .. up to ``retries`` times; ``timeout_s`` after the last one
  the ticket ends TIMED_OUT (result_code -1). Default 0.5 s and 3 retries: sends at 0, 0.5, 1.0,
  1.5 s, timed out at 2.0 s.
- COMMAND_ACK ACCEPTED ends it ACCEPTED; IN_PROGRESS stops the retries and waits up to
  ``in_progress_timeout_s`` after that ack for the final one; any other result ends it DENIED
  with that MAV_RESULT code.
- One command of each MAV_CMD id is in flight at once, because COMMAND_ACK names only the id: with
  two outstanding, an ack could not be told apart. A request for an id that is busy QUEUES behind
  it (FIFO, sent when the one before ends) rather than superseding it: superseding would let the
  late ack of the old command (say ARM accepted) resolve the new one (say FORCE_DISARM), which is the
  dangerous misreading. A request equal to the last one queued or in flight for its id joins that
  ticket instead of sending twice. The worst-case wait is one command's full retry cycle
  (``timeout_s * (retries + 1)``, 2 s by default); TERMINATE (185) has its own id and never waits
  behind arming. The mission confirms the outcome from HEARTBEAT anyway.

Command parameters (PX4_FACTS.md): ARM 400/1, DISARM 400/0, FORCE_DISARM 400/0 with param2 21196,
mode changes DO_SET_MODE 176 with param1 = CUSTOM_MODE_ENABLED (| SAFETY_ARMED when armed),
param2 main, param3 sub (OFFBOARD 6; AUTO.LAND 4/6; AUTO.LOITER 4/3), TAKEOFF NAV_TAKEOFF 22 with
param7 = altitude AMSL (PX4 reads it so): home AMSL + the requested height when home is known, NaN
(PX4 then uses MIS_TAKEOFF_ALT) when not; TERMINATE DO_FLIGHTTERMINATION 185 with param1 1.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from companion.messages import (
    CommandAck,
    CommandKind,
    CommandRequest,
    CommandResult,
    CommandStatus,
    MainMode,
)

NAN = math.nan
FORCE_MAGIC = 21196.0


@dataclass(frozen=True, slots=True)
class CommandSpec:
    """One COMMAND_LONG: the MAV_CMD id, its seven params and a name for messages."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    label: str


def _mode_spec(main: int, sub: int, armed: bool, label: str) -> CommandSpec:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, (float(base), float(main), float(sub), 0, 0, 0, 0), label)


def command_for(req: CommandRequest, armed: bool = False, home_amsl_m: float = NAN) -> CommandSpec:
    """The COMMAND_LONG that carries ``req`` to PX4 (``armed``: the autopilot's current state)."""
    k = req.kind
    name = k.value
    if k is CommandKind.ARM:
        return CommandSpec(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), name)
    if k is CommandKind.DISARM:
        return CommandSpec(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0, 0, 0, 0, 0, 0), name)
    if k is CommandKind.FORCE_DISARM:
        return CommandSpec(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, FORCE_MAGIC, 0, 0, 0, 0, 0), name)
    if k is CommandKind.SET_MODE_OFFBOARD:
        return _mode_spec(MainMode.OFFBOARD, 0, armed, name)
    if k is CommandKind.SET_MODE_LAND:
        return _mode_spec(MainMode.AUTO, 6, armed, name)  # AUTO.LAND
    if k is CommandKind.SET_MODE_HOLD:
        return _mode_spec(MainMode.AUTO, 3, armed, name)  # AUTO.LOITER
    if k is CommandKind.TAKEOFF:
        if not math.isfinite(req.altitude_m) or req.altitude_m <= 0.0:
            raise ValueError(f"takeoff needs a positive altitude_m, got {req.altitude_m}")
        alt = home_amsl_m + req.altitude_m if math.isfinite(home_amsl_m) else NAN
        return CommandSpec(mavlink.MAV_CMD_NAV_TAKEOFF, (NAN, 0, 0, NAN, NAN, NAN, alt), name)
    if k is CommandKind.TERMINATE:
        return CommandSpec(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, (1, 0, 0, 0, 0, 0, 0), name)
    raise ValueError(f"unknown command kind {k!r}")


def result_name(code: int) -> str:
    """MAV_RESULT code -> its name (ACCEPTED, DENIED, ..), or 'NO_ANSWER' for -1."""
    if code < 0:
        return "NO_ANSWER"
    entry = mavlink.enums["MAV_RESULT"].get(code)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else f"UNKNOWN_{code}"


class CommandTicket:
    """A command's progress. ``status`` is PENDING until it ends; then ``result`` is set.

    ``result`` (a CommandResult) exists for tickets of a CommandRequest; tickets of a raw
    CommandSpec (stream requests) carry the same facts in ``status`` / ``result_code``.
    """

    __slots__ = (
        "request", "spec", "status", "result_code", "attempts", "t_submitted_s", "t_last_sent_s",
        "t_done_s", "in_progress", "_deadline_s", "result",
    )

    def __init__(self, spec: CommandSpec, t_s: float, request: CommandRequest | None = None) -> None:
        self.request = request
        self.spec = spec
        self.status = CommandStatus.PENDING
        self.result_code = -1
        self.attempts = 0
        self.t_submitted_s = t_s
        self.t_last_sent_s = NAN
        self.t_done_s = NAN
        self.in_progress = False
        self._deadline_s = math.inf
        self.result: CommandResult | None = None

    @property
    def done(self) -> bool:
        return self.status is not CommandStatus.PENDING

    def describe(self) -> str:
        """One line for logs and errors: what was asked and how it ended."""
        what = f"{self.spec.label} (MAV_CMD {self.spec.command})"
        if self.status is CommandStatus.ACCEPTED:
            return f"{what} accepted after {self.attempts} transmission(s)"
        if self.status is CommandStatus.DENIED:
            return f"{what} refused by the autopilot: MAV_RESULT {self.result_code} ({result_name(self.result_code)})"
        if self.status is CommandStatus.TIMED_OUT:
            extra = " (last answer: IN_PROGRESS)" if self.in_progress else ""
            return f"{what} unanswered after {self.attempts} transmission(s){extra}"
        return f"{what} pending ({self.attempts} transmission(s))"

    def __repr__(self) -> str:
        return f"CommandTicket({self.describe()})"


def describe(result: CommandResult) -> str:
    """One line for a CommandResult (the dataclass itself carries no behaviour)."""
    if result.status is CommandStatus.ACCEPTED:
        return f"{result.kind.value} accepted after {result.attempts} transmission(s)"
    if result.status is CommandStatus.DENIED:
        return (
            f"{result.kind.value} refused by the autopilot: MAV_RESULT {result.result_code} "
            f"({result_name(result.result_code)})"
        )
    if result.status is CommandStatus.TIMED_OUT:
        return f"{result.kind.value} unanswered after {result.attempts} transmission(s)"
    return f"{result.kind.value} pending"


class CommandSender:
    """Acknowledged COMMAND_LONG delivery, one in flight per MAV_CMD id (see the module doc)."""

    def __init__(self, timeout_s: float, retries: int, in_progress_timeout_s: float = 5.0) -> None:
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.in_progress_timeout_s = float(in_progress_timeout_s)
        self._in_flight: dict[int, CommandTicket] = {}
        self._queued: dict[int, deque[CommandTicket]] = {}
        self._sends: list[tuple[CommandSpec, int]] = []
        self.stats: Counter[str] = Counter()

    # --- inputs ---------------------------------------------------------------------------

    def submit(
        self, req: CommandRequest, t_s: float, armed: bool = False, home_amsl_m: float = NAN
    ) -> CommandTicket:
        """Ask for ``req`` at ``t_s``; the first COMMAND_LONG is in ``take_sends()`` unless queued."""
        spec = command_for(req, armed, home_amsl_m)
        return self.submit_spec(spec, t_s, req)

    def submit_spec(
        self, spec: CommandSpec, t_s: float, request: CommandRequest | None = None
    ) -> CommandTicket:
        queue = self._queued.setdefault(spec.command, deque())
        last = queue[-1] if queue else self._in_flight.get(spec.command)
        if last is not None and last.spec == spec:
            self.stats["joined"] += 1
            return last
        ticket = CommandTicket(spec, t_s, request)
        if spec.command in self._in_flight:
            queue.append(ticket)
            self.stats["queued"] += 1
        else:
            self._start(ticket, t_s)
        return ticket

    def on_ack(self, ack: CommandAck) -> CommandTicket | None:
        """Match a COMMAND_ACK to the command in flight with its id; the ticket if it ended."""
        ticket = self._in_flight.get(ack.command)
        if ticket is None:
            self.stats["unexpected_acks"] += 1
            return None
        if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
            ticket.in_progress = True
            ticket._deadline_s = ack.t_s + self.in_progress_timeout_s
            return None
        status = CommandStatus.ACCEPTED if ack.result == mavlink.MAV_RESULT_ACCEPTED else CommandStatus.DENIED
        self._finish(ticket, status, ack.result, ack.t_s)
        return ticket

    def tick(self, t_s: float) -> list[CommandTicket]:
        """Retransmit or time out what is due at ``t_s``; the tickets that ended."""
        ended: list[CommandTicket] = []
        for ticket in list(self._in_flight.values()):
            if t_s < ticket._deadline_s:
                continue
            if not ticket.in_progress and ticket.attempts <= self.retries:
                self._transmit(ticket, t_s)
            else:
                self._finish(ticket, CommandStatus.TIMED_OUT, -1, t_s)
                ended.append(ticket)
        return ended

    # --- outputs --------------------------------------------------------------------------

    def take_sends(self) -> list[tuple[CommandSpec, int]]:
        """The COMMAND_LONGs to transmit now, as (spec, confirmation), in order."""
        out, self._sends = self._sends, []
        return out

    @property
    def in_flight(self) -> dict[int, CommandTicket]:
        return dict(self._in_flight)

    def busy(self, command: int) -> bool:
        return command in self._in_flight

    # --- internals ------------------------------------------------------------------------

    def _start(self, ticket: CommandTicket, t_s: float) -> None:
        self._in_flight[ticket.spec.command] = ticket
        self._transmit(ticket, t_s)

    def _transmit(self, ticket: CommandTicket, t_s: float) -> None:
        self._sends.append((ticket.spec, ticket.attempts))  # confirmation = attempts so far
        ticket.attempts += 1
        ticket.t_last_sent_s = t_s
        ticket._deadline_s = t_s + self.timeout_s
        if ticket.attempts > 1:
            self.stats["retransmissions"] += 1

    def _finish(self, ticket: CommandTicket, status: CommandStatus, code: int, t_s: float) -> None:
        ticket.status = status
        ticket.result_code = code
        ticket.t_done_s = t_s
        if ticket.request is not None:
            ticket.result = CommandResult(
                t_s=t_s, kind=ticket.request.kind, status=status, result_code=code, attempts=ticket.attempts
            )
        self.stats[status.value] += 1
        command = ticket.spec.command
        del self._in_flight[command]
        queue = self._queued.get(command)
        if queue:
            self._start(queue.popleft(), t_s)

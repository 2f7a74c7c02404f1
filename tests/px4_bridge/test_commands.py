import math

import pytest

from companion.messages import CommandAck, CommandKind, CommandRequest, CommandStatus
from px4_bridge.commands import CommandSender, command_for, describe

K = CommandKind


def req(kind: CommandKind, t_s: float = 0.0, altitude_m: float = math.nan) -> CommandRequest:
    return CommandRequest(t_s=t_s, kind=kind, altitude_m=altitude_m)


@pytest.mark.parametrize(
    "kind, armed, command, params",
    [
        (K.ARM, False, 400, (1, 0, 0, 0, 0, 0, 0)),
        (K.DISARM, True, 400, (0, 0, 0, 0, 0, 0, 0)),
        (K.FORCE_DISARM, True, 400, (0, 21196, 0, 0, 0, 0, 0)),
        (K.SET_MODE_OFFBOARD, False, 176, (1, 6, 0, 0, 0, 0, 0)),
        (K.SET_MODE_OFFBOARD, True, 176, (129, 6, 0, 0, 0, 0, 0)),
        (K.SET_MODE_LAND, True, 176, (129, 4, 6, 0, 0, 0, 0)),
        (K.SET_MODE_HOLD, False, 176, (1, 4, 3, 0, 0, 0, 0)),
        (K.TERMINATE, True, 185, (1, 0, 0, 0, 0, 0, 0)),
    ],
)
def test_command_params(kind, armed, command, params):
    spec = command_for(req(kind), armed=armed)
    assert spec.command == command
    assert spec.params == params


def test_takeoff_altitude_is_amsl_when_home_is_known():
    spec = command_for(req(K.TAKEOFF, altitude_m=5.0), home_amsl_m=488.0)
    assert spec.command == 22 and spec.params[6] == 493.0
    assert math.isnan(spec.params[4]) and math.isnan(spec.params[5])  # lat/lon: here
    assert math.isnan(command_for(req(K.TAKEOFF, altitude_m=5.0)).params[6])  # PX4 uses MIS_TAKEOFF_ALT
    with pytest.raises(ValueError, match="altitude"):
        command_for(req(K.TAKEOFF))


def sender() -> CommandSender:
    return CommandSender(timeout_s=0.5, retries=3, in_progress_timeout_s=5.0)


def test_accepted_on_ack():
    s = sender()
    t = s.submit(req(K.ARM), 10.0)
    sends = s.take_sends()
    assert [(spec.command, conf) for spec, conf in sends] == [(400, 0)]
    assert t.result is None and t.status is CommandStatus.PENDING
    assert s.on_ack(CommandAck(10.03, 400, 0)) is t
    assert t.result is not None
    assert (t.result.status, t.result.result_code, t.result.attempts, t.result.t_s) == (
        CommandStatus.ACCEPTED, 0, 1, 10.03
    )
    assert t.result.kind is K.ARM
    s.tick(20.0)
    assert s.take_sends() == []


def test_denied_carries_the_result_code_and_a_clear_message():
    s = sender()
    t = s.submit(req(K.SET_MODE_OFFBOARD), 0.0)
    s.on_ack(CommandAck(0.01, 176, 4))  # MAV_RESULT_FAILED
    assert t.result.status is CommandStatus.DENIED and t.result.result_code == 4
    assert describe(t.result) == "offboard refused by the autopilot: MAV_RESULT 4 (FAILED)"
    assert "refused" in t.describe() and "MAV_CMD 176" in t.describe()


def test_timeout_with_retries_at_the_configured_times():
    s = sender()
    t = s.submit(req(K.ARM), 0.0)
    sent = [(0.0, c) for _, c in s.take_sends()]
    time = 0.0
    while not t.done and time < 5.0:
        time = round(time + 0.01, 2)
        s.tick(time)
        sent += [(time, c) for _, c in s.take_sends()]
    assert sent == [(0.0, 0), (0.5, 1), (1.0, 2), (1.5, 3)]
    assert t.status is CommandStatus.TIMED_OUT and t.t_done_s == 2.0
    assert (t.result.result_code, t.result.attempts) == (-1, 4)
    assert describe(t.result) == "arm unanswered after 4 transmission(s)"
    assert s.stats["retransmissions"] == 3


def test_in_progress_stops_retries_and_waits_for_the_final_ack():
    s = sender()
    t = s.submit(req(K.TAKEOFF, altitude_m=3.0), 0.0)
    s.take_sends()
    s.on_ack(CommandAck(0.2, 22, 5))  # IN_PROGRESS
    for k in range(1, 40):
        s.tick(0.2 + k * 0.1)
    assert s.take_sends() == [] and not t.done
    s.on_ack(CommandAck(4.1, 22, 0))
    assert t.result.status is CommandStatus.ACCEPTED and t.result.attempts == 1


def test_in_progress_then_silence_times_out_after_the_in_progress_timeout():
    s = sender()
    t = s.submit(req(K.TAKEOFF, altitude_m=3.0), 0.0)
    s.on_ack(CommandAck(0.2, 22, 5))
    s.tick(5.19)
    assert not t.done
    s.tick(5.2)
    assert t.status is CommandStatus.TIMED_OUT and "IN_PROGRESS" in t.describe()


def test_same_id_queues_and_equal_request_joins():
    s = sender()
    arm = s.submit(req(K.ARM), 0.0)
    again = s.submit(req(K.ARM), 0.1)
    assert again is arm
    force = s.submit(req(K.FORCE_DISARM), 0.2)
    term = s.submit(req(K.TERMINATE), 0.2)  # another id: not held up
    assert [(spec.label, c) for spec, c in s.take_sends()] == [("arm", 0), ("terminate", 0)]
    s.on_ack(CommandAck(0.3, 400, 0))
    assert arm.status is CommandStatus.ACCEPTED and not force.done
    assert [(spec.label, spec.params[1]) for spec, _ in s.take_sends()] == [("force_disarm", 21196.0)]
    s.on_ack(CommandAck(0.35, 400, 0))
    assert force.status is CommandStatus.ACCEPTED and force.t_done_s == 0.35
    assert not term.done
    assert s.stats["queued"] == 1 and s.stats["joined"] == 1


def test_unexpected_ack_is_counted():
    s = sender()
    assert s.on_ack(CommandAck(1.0, 400, 0)) is None
    assert s.stats["unexpected_acks"] == 1

"""MAVLink bridge between the companion and a PX4 autopilot (pymavlink under asyncio).

Layers, from pure to IO:
- ``timesync.AutopilotClockOffset``: autopilot boot time -> companion clock (running minimum of
  receive - stamp over a window, TIMESYNC round trips as lower bounds, reset on reboot).
- ``codec.MavlinkCodec``: bytes -> the typed messages of companion/messages.py (own framing with
  one-byte resync, every rejected byte counted in ``stats``), and the encoders.
- ``commands.CommandSender``: COMMAND_LONG with ack, retries, IN_PROGRESS, one in flight per id
  (later ones queue); ``streams.StreamRequester``: SET_MESSAGE_INTERVAL, renewed after reboots.
- ``link.AutopilotLink``: the synchronous core (receive / tick / submit / send_setpoint / drain),
  used as is by lockstep SITL.
- ``transport`` (UDP, TCP, serial by URL) and ``bridge.Bridge``: the asyncio edge.
"""

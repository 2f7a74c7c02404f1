"""MAVLink bridge between the companion and a PX4 autopilot (pymavlink under asyncio)."""

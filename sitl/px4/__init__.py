"""PX4's autopilot side of the emulator: parameters, commander, land detector, position control, MAVLink."""

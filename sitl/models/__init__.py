"""JSBSim aircraft definitions the emulator generates from its configuration."""

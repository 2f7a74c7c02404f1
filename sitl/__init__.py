"""PX4 emulator (SITL shim), multirotor dynamics, moving platform and rendered camera."""

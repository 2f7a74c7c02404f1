"""deckland: vision-based landing of a PX4 quadrotor on a moving platform (companion side)."""
__version__ = "0.1.0"

"""Default configuration files, installed as the package deckland_config."""

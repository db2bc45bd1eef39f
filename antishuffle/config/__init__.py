"""Configuration files: TOML data validated at load, with errors that name file and key."""

from antishuffle.config.loader import ConfigError, load_model, read_toml

__all__ = ["ConfigError", "load_model", "read_toml"]

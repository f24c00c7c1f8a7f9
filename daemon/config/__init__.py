"""The daemon's validated configuration: models in ``models``, YAML loading and errors in ``loader``."""

from daemon.config.loader import ConfigError, load_config, parse_config
from daemon.config.models import Config

__all__ = ["Config", "ConfigError", "load_config", "parse_config"]

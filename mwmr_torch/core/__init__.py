"""Plumbing every layer uses: the config schema and loader, numbers and matrices from YAML, the
component registries' machinery, atomic file writes."""
from .config import ConfigError, load

__all__ = ["ConfigError", "load"]

"""Re-export of :mod:`umdepth.config.schema` (the typed, validated config sections)."""

from umdepth.config.schema import ConfigError, from_dict, replace_path, spec, to_dict

__all__ = ["ConfigError", "spec", "from_dict", "to_dict", "replace_path"]

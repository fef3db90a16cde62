"""CLI subcommands that are not owned by a library package (config, prepare, ...)."""

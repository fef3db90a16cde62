# The embedded default: the dataclass defaults of umdepth.config, nothing overridden.
{}

"""Re-export of :mod:`umdepth.config.sections` (the pipeline's params sections)."""

from umdepth.config.sections import (
    BaselinesSection,
    EvaluationSection,
    ModelsSection,
    StudentRunConfig,
    TeacherRunConfig,
    TrainingSection,
    VariantConfig,
    default_ablations,
    flatten_overrides,
    nest_overrides,
    parse_resolution,
)

__all__ = [
    "ModelsSection",
    "TeacherRunConfig",
    "StudentRunConfig",
    "TrainingSection",
    "VariantConfig",
    "BaselinesSection",
    "EvaluationSection",
    "default_ablations",
    "flatten_overrides",
    "nest_overrides",
    "parse_resolution",
]

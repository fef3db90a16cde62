"""Training infrastructure: one loop (:func:`train`) for every stage.

- :mod:`~umdepth.training.config`: :class:`TrainConfig` (length, Adam, schedule, freeze,
  checkpoints, determinism, precision, logging);
- :mod:`~umdepth.training.schedule`: lr x0.1 for the final part and the teacher freeze, with one
  optimiser and one scheduler for the whole run;
- :mod:`~umdepth.training.checkpoint`: atomic, verified, bounded checkpoints and resume lookup;
- :mod:`~umdepth.training.determinism` and :mod:`~umdepth.training.data_order`: seeds, RNG
  states, a data stream that resumes exactly;
- :mod:`~umdepth.training.progress`: tqdm bar / plain log lines, images/s;
- :mod:`~umdepth.training.loop`: :func:`train`;
- :mod:`~umdepth.training.teacher_step`: the teacher stage's model and step function (imported
  on its own: it pulls in the networks and losses).
"""

from umdepth.training.checkpoint import CheckpointError, ParamsMismatchError, load_weights
from umdepth.training.config import TrainConfig
from umdepth.training.determinism import seed_everything
from umdepth.training.loop import NonFiniteLossError, StepContext, StepEnd, TrainResult, train

__all__ = [
    "TrainConfig",
    "train",
    "StepContext",
    "StepEnd",
    "TrainResult",
    "NonFiniteLossError",
    "CheckpointError",
    "ParamsMismatchError",
    "load_weights",
    "seed_everything",
]

"""The official ManyDepth and Monodepth2 code as peers: imported and called, never copied.

The differential tests (``tests/test_peers_differential.py``) and the side-by-side training-step benchmark
(``benchmarks/bench_peers.py``) run the official code next to ours. It comes from the registry packages
``manydepth`` and ``monodepth2`` (the ``peers`` extra; ``make setup`` installs them with ``--no-deps`` at
the versions pinned in constraints.txt). They need modules that are not in this environment; each is
replaced here, and only when the real one cannot be imported:

- ``torchvision``: the real wheel does not load beside this CPU torch. :func:`install_torchvision_standin`
  serves :mod:`umdepth.peers.torchvision_standin` (torchvision's ResNets on umdepth's blocks).
- ``tensorboardX``: imported at module level by the peers' trainers, used only for logging, which our
  drivers never call: a writer that records nothing.
- ``manydepth.datasets``: the ``manydepth`` wheel ships without its ``datasets`` package, which its
  ``trainer`` and ``evaluate_depth`` import at module level: dataset names that hold no data (our drivers
  feed batches to ``Trainer.process_batch`` directly).

The ``monodepth2`` wheel installs its modules at the top level (``layers``, ``networks``, ``utils``, ...);
:func:`monodepth2_module` loads one by file under a private name (``umdepth_peer_monodepth2.<name>``), so
nothing depends on what else answers to ``import layers``.
"""

from umdepth.peers.official import (
    PEER_DISTRIBUTIONS,
    build_manydepth_trainer,
    import_manydepth,
    install_torchvision_standin,
    is_standin,
    manydepth_inputs,
    manydepth_train_step,
    monodepth2_module,
    peers_missing,
)

__all__ = [
    "PEER_DISTRIBUTIONS",
    "build_manydepth_trainer",
    "import_manydepth",
    "install_torchvision_standin",
    "is_standin",
    "manydepth_inputs",
    "manydepth_train_step",
    "monodepth2_module",
    "peers_missing",
]

"""The pipeline stages of ``dvc.yaml``: one module per stage family, each a ``run_<stage>(params, ...)``.

A stage picks its params section(s), calls the library, writes its outputs under ``artifacts/`` (or
``reports/``) and logs a run to MLflow (:mod:`umdepth.tracking`). The entries in ``pipelines/`` are a few
lines each; this package holds the logic so it can be tested without DVC.

- :mod:`.sections`: the params sections (models, training runs, ablations, baselines, evaluation);
- :mod:`.runs`: where each run and model lives (artifact folders, the model registry);
- :mod:`.flow`: ``prepare_flow@<set>``;
- :mod:`.train`: ``train_teacher``, ``train_student``, ``train_ablation``, ``train_baseline``,
  ``train_cityscapes`` (+ extra resolutions); :mod:`.train_odometry`: ``train_odometry``;
- :mod:`.evaluate`: ``evaluate@<model>`` (metrics JSON, predictions, trajectories);
- :mod:`.report`: ``report`` (Tables I-IV, figures, plot data);
- :mod:`.compare`: ``umdepth compare`` (ablation rows side by side);
- :mod:`.identity`: what a training run is beyond its params (the code and data it read): resume rules;
- :mod:`.graph`: the code deps of every stage of ``dvc.yaml``, derived from the import graph;
- :mod:`.entry`: how a stage entry ends (one line naming what failed; ``UMDEPTH_DEBUG=1``: the traceback).
"""

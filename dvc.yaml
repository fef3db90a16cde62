# The paper as one `dvc repro`. Each stage is a thin entry in pipelines/ (run with `python -m`, so the
# workspace's own umdepth/ is imported: in a queued experiment's temporary copy too); its `deps` list
# the source files it imports (DVC cannot see Python imports: derived from the import graph, a folder
# where all its files are imported, by `python -m umdepth.stages.graph`, which rewrites the code deps of
# this file; a test fails when they differ), then the data it reads, and its `params` the keys it reads.
# Every output is cached (so `dvc checkout`, `dvc exp run --queue/--temp` and a fresh clone with the
# cache bring trained weights back without retraining) and `persist: true` (DVC does not delete it
# before the stage runs: a stage that fails, on a params typo or an MLflow outage, leaves the previous
# outputs in place; each is replaced atomically once the stage succeeds). A training run's
# `checkpoints/` folder is resume state, not an output: a killed stage resumes from it when its
# params, code and data are unchanged (umdepth.stages.identity) and starts over otherwise.
#
# Seeds: the compared runs (student, ManyDepth-like baseline, every Table IV row) are matrix stages
# over `report.seeds`; changing one ablation row (`ablations.<row>`) re-runs only
# train_ablation@<row>-*, evaluate_ablation@<row>-* and report.
vars:
  - evaluated:  # evaluate@<model> of the unseeded models: the weights and data it reads, what it writes
      teacher: {weights: artifacts/train_teacher/model.pt, data: artifacts/prepare_kitti_raw, out: predictions.npz, metrics: metrics.json}
      odometry_teacher: {weights: artifacts/train_teacher/model.pt, data: artifacts/prepare_odometry, out: trajectories, metrics: odometry.json}
      odometry: {weights: artifacts/train_odometry/model.pt, data: artifacts/train_odometry/trajectories, out: trajectories, metrics: odometry.json}
      cityscapes_teacher: {weights: artifacts/train_cityscapes/model.pt, data: artifacts/prepare_cityscapes, out: predictions.npz, metrics: metrics.json}
      cityscapes_student: {weights: artifacts/train_cityscapes/model.pt, data: artifacts/prepare_cityscapes, out: predictions.npz, metrics: metrics.json}
      cityscapes_manydepth: {weights: artifacts/train_cityscapes_baseline/manydepth/model.pt, data: artifacts/prepare_cityscapes, out: predictions.npz, metrics: metrics.json}
  - baseline_names: [manydepth]  # the keys of the `baselines` params section

stages:
  prepare_kitti_raw:
    cmd: python -m pipelines.prepare_kitti_raw
    deps:
      - pipelines/prepare_kitti_raw.py
      - umdepth/__init__.py
      - umdepth/atomic.py
      - umdepth/cli.py
      - umdepth/commands/__init__.py
      - umdepth/commands/config_cmd.py
      - umdepth/commands/prepare_cmd.py
      - umdepth/config
      - umdepth/data
      - umdepth/lazy.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/entry.py
      - umdepth/tracking.py
    params:
      - data.kitti_raw
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.kitti_raw
    outs:
      - artifacts/prepare_kitti_raw:
          persist: true

  prepare_odometry:
    cmd: python -m pipelines.prepare_odometry
    deps:
      - pipelines/prepare_odometry.py
      - umdepth/__init__.py
      - umdepth/atomic.py
      - umdepth/cli.py
      - umdepth/commands/__init__.py
      - umdepth/commands/config_cmd.py
      - umdepth/commands/prepare_cmd.py
      - umdepth/config
      - umdepth/data
      - umdepth/lazy.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/entry.py
      - umdepth/tracking.py
    params:
      - data.odometry
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.odometry
    outs:
      - artifacts/prepare_odometry:
          persist: true

  prepare_cityscapes:
    cmd: python -m pipelines.prepare_cityscapes
    deps:
      - pipelines/prepare_cityscapes.py
      - umdepth/__init__.py
      - umdepth/atomic.py
      - umdepth/cli.py
      - umdepth/commands/__init__.py
      - umdepth/commands/config_cmd.py
      - umdepth/commands/prepare_cmd.py
      - umdepth/config
      - umdepth/data
      - umdepth/lazy.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/entry.py
      - umdepth/tracking.py
    params:
      - data.cityscapes
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.cityscapes
    outs:
      - artifacts/prepare_cityscapes:
          persist: true

  # ---- optical-flow cache of the training pairs (frozen flow teacher, computed once) ------------
  prepare_flow:
    foreach:
      kitti: {prepare: artifacts/prepare_kitti_raw, run: student}
      odometry: {prepare: artifacts/prepare_odometry, run: odometry}
      cityscapes: {prepare: artifacts/prepare_cityscapes, run: cityscapes}
    do:
      cmd: python -m pipelines.prepare_flow ${key}
      deps:
        - pipelines/prepare_flow.py
        - umdepth/__init__.py
        - umdepth/allocator.py
        - umdepth/atomic.py
        - umdepth/config
        - umdepth/data/__init__.py
        - umdepth/data/augment.py
        - umdepth/data/cityscapes.py
        - umdepth/data/depth_gt.py
        - umdepth/data/images.py
        - umdepth/data/kitti_calib.py
        - umdepth/data/kitti_odometry.py
        - umdepth/data/kitti_poses.py
        - umdepth/data/kitti_raw.py
        - umdepth/data/manifest.py
        - umdepth/data/splits.py
        - umdepth/data/synthetic/__init__.py
        - umdepth/data/synthetic/truth.py
        - umdepth/data/velodyne.py
        - umdepth/lazy.py
        - umdepth/models/__init__.py
        - umdepth/models/flow
        - umdepth/paths.py
        - umdepth/schema.py
        - umdepth/seeding.py
        - umdepth/stages/__init__.py
        - umdepth/stages/common.py
        - umdepth/stages/entry.py
        - umdepth/stages/flow.py
        - umdepth/stages/runs.py
        - umdepth/stages/sections.py
        - umdepth/tracking.py
        - umdepth/training/__init__.py
        - umdepth/training/checkpoint.py
        - umdepth/training/config.py
        - umdepth/training/data_order.py
        - umdepth/training/determinism.py
        - umdepth/training/distributed.py
        - umdepth/training/flow_cache.py
        - umdepth/training/loop.py
        - umdepth/training/precision.py
        - umdepth/training/progress.py
        - umdepth/training/schedule.py
        - ${item.prepare}
      params:
        - models.flow
        - flow_cache
        - training.${item.run}.height
        - training.${item.run}.width
        - training.${item.run}.step
        - report.extra_resolutions
      outs:
        - artifacts/prepare_flow/${key}:
            persist: true

  # ---- training ---------------------------------------------------------------------------------
  train_teacher:
    cmd: python -m pipelines.train_teacher
    deps:
      - pipelines/train_teacher.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_kitti_raw
    params:
      - data.kitti_raw
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.kitti_raw
      - models.teacher
      - models.pose
      - training.defaults.train
      - training.defaults.augment
      - training.defaults.objective.terms
      - training.defaults.objective.weights.photometric
      - training.defaults.objective.weights.smoothness
      - training.defaults.objective.scales
      - training.defaults.objective.alpha
      - training.defaults.objective.ssim_window
      - training.defaults.objective.photometric_mask
      - training.defaults.objective.automask_noise
      - training.defaults.objective.smoothness_scale_decay
      - training.defaults.objective.padding_mode
      - training.teacher
    outs:
      - artifacts/train_teacher/train_log.jsonl:
          persist: true
      - artifacts/train_teacher/model.pt:
          persist: true
      - artifacts/train_teacher/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_teacher/metrics.json:
          persist: true
      - artifacts/train_teacher/train_log.csv:
          persist: true
      - artifacts/train_teacher/val_log.csv:
          persist: true

  train_student:
    matrix:
      seed: ${report.seeds}
    cmd: python -m pipelines.train_student student student --seed ${item.seed}
    deps:
      - pipelines/train_student.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_kitti_raw
      - artifacts/prepare_flow/kitti
      - artifacts/train_teacher/model.pt
    params:
      - data.kitti_raw
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.kitti_raw
      - models
      - flow_cache
      - training.defaults
      - training.student
    outs:
      - artifacts/train_student/seed${item.seed}/train_log.jsonl:
          persist: true
      - artifacts/train_student/seed${item.seed}/model.pt:
          persist: true
      - artifacts/train_student/seed${item.seed}/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_student/seed${item.seed}/metrics.json:
          persist: true
      - artifacts/train_student/seed${item.seed}/train_log.csv:
          persist: true
      - artifacts/train_student/seed${item.seed}/val_log.csv:
          persist: true

  train_baseline:
    matrix:
      name: ${baseline_names}
      seed: ${report.seeds}
    cmd: python -m pipelines.train_student baseline ${item.name} --seed ${item.seed}
    deps:
      - pipelines/train_student.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_kitti_raw
      - artifacts/prepare_flow/kitti
      - artifacts/train_teacher/model.pt
    params:
      - data.kitti_raw
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.kitti_raw
      - models
      - flow_cache
      - training.defaults
      - training.student
      - baselines.${item.name}
    outs:
      - artifacts/train_baseline/${item.name}/seed${item.seed}/train_log.jsonl:
          persist: true
      - artifacts/train_baseline/${item.name}/seed${item.seed}/model.pt:
          persist: true
      - artifacts/train_baseline/${item.name}/seed${item.seed}/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_baseline/${item.name}/seed${item.seed}/metrics.json:
          persist: true
      - artifacts/train_baseline/${item.name}/seed${item.seed}/train_log.csv:
          persist: true
      - artifacts/train_baseline/${item.name}/seed${item.seed}/val_log.csv:
          persist: true

  train_ablation:
    matrix:
      row: ${ablations}
      seed: ${report.seeds}
    cmd: python -m pipelines.train_student ablation ${item.row} --seed ${item.seed}
    deps:
      - pipelines/train_student.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_kitti_raw
      - artifacts/prepare_flow/kitti
      - artifacts/train_teacher/model.pt
    params:
      - data.kitti_raw
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.kitti_raw
      - models
      - flow_cache
      - training.defaults
      - training.student
      - ablations.${item.row}
    outs:
      - artifacts/train_ablation/${item.row}/seed${item.seed}/train_log.jsonl:
          persist: true
      - artifacts/train_ablation/${item.row}/seed${item.seed}/model.pt:
          persist: true
      - artifacts/train_ablation/${item.row}/seed${item.seed}/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_ablation/${item.row}/seed${item.seed}/metrics.json:
          persist: true
      - artifacts/train_ablation/${item.row}/seed${item.seed}/train_log.csv:
          persist: true
      - artifacts/train_ablation/${item.row}/seed${item.seed}/val_log.csv:
          persist: true

  train_odometry:
    cmd: python -m pipelines.train_odometry
    deps:
      - pipelines/train_odometry.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/evaluation/__init__.py
      - umdepth/evaluation/errors.py
      - umdepth/evaluation/odometry.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/stages/train_odometry.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/odometry_inference.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_odometry
      - artifacts/prepare_flow/odometry
      - artifacts/train_teacher/model.pt
    params:
      - data.odometry
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.odometry
      - models
      - flow_cache
      - training.defaults
      - training.odometry
    outs:
      - artifacts/train_odometry/train_log.jsonl:
          persist: true
      - artifacts/train_odometry/model.pt:
          persist: true
      - artifacts/train_odometry/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_odometry/pose_net.pt:
          persist: true
      - artifacts/train_odometry/trajectories:
          persist: true
      - artifacts/train_odometry/metrics.json:
          persist: true
      - artifacts/train_odometry/train_log.csv:
          persist: true

  train_cityscapes:
    cmd: python -m pipelines.train_cityscapes
    deps:
      - pipelines/train_cityscapes.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_cityscapes
      - artifacts/prepare_flow/cityscapes
      - artifacts/train_teacher/model.pt
      - artifacts/train_student/seed0/model.pt  # training.cityscapes.init_student_from_kitti (seed 0: umdepth.stages.train.KITTI_INIT_SEED)
    params:
      - data.cityscapes
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.cityscapes
      - models
      - flow_cache
      - training.defaults
      - training.cityscapes
    outs:
      - artifacts/train_cityscapes/train_log.jsonl:
          persist: true
      - artifacts/train_cityscapes/model.pt:
          persist: true
      - artifacts/train_cityscapes/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_cityscapes/metrics.json:
          persist: true
      - artifacts/train_cityscapes/train_log.csv:
          persist: true

  train_cityscapes_baseline:
    foreach: ${baseline_names}
    do:
      cmd: python -m pipelines.train_cityscapes --baseline ${item}
      deps:
        - pipelines/train_cityscapes.py
        - umdepth/__init__.py
        - umdepth/allocator.py
        - umdepth/atomic.py
        - umdepth/config
        - umdepth/data/__init__.py
        - umdepth/data/augment.py
        - umdepth/data/cityscapes.py
        - umdepth/data/depth_gt.py
        - umdepth/data/images.py
        - umdepth/data/kitti_calib.py
        - umdepth/data/kitti_odometry.py
        - umdepth/data/kitti_poses.py
        - umdepth/data/kitti_raw.py
        - umdepth/data/manifest.py
        - umdepth/data/splits.py
        - umdepth/data/synthetic/__init__.py
        - umdepth/data/synthetic/truth.py
        - umdepth/data/velodyne.py
        - umdepth/geometry
        - umdepth/lazy.py
        - umdepth/losses
        - umdepth/models/__init__.py
        - umdepth/models/bins.py
        - umdepth/models/build.py
        - umdepth/models/cost_volume.py
        - umdepth/models/depth_decoder.py
        - umdepth/models/encoders
        - umdepth/models/pbu_hrnet.py
        - umdepth/models/pose.py
        - umdepth/models/prompt.py
        - umdepth/models/refine.py
        - umdepth/models/scan.py
        - umdepth/models/scan_chunked.py
        - umdepth/models/student.py
        - umdepth/models/teacher.py
        - umdepth/models/uncertainty_head.py
        - umdepth/models/weights.py
        - umdepth/paths.py
        - umdepth/schema.py
        - umdepth/seeding.py
        - umdepth/stages/__init__.py
        - umdepth/stages/common.py
        - umdepth/stages/entry.py
        - umdepth/stages/identity.py
        - umdepth/stages/runs.py
        - umdepth/stages/sections.py
        - umdepth/stages/train.py
        - umdepth/tracking.py
        - umdepth/training/__init__.py
        - umdepth/training/checkpoint.py
        - umdepth/training/config.py
        - umdepth/training/data_order.py
        - umdepth/training/determinism.py
        - umdepth/training/distributed.py
        - umdepth/training/flow_cache.py
        - umdepth/training/loop.py
        - umdepth/training/precision.py
        - umdepth/training/progress.py
        - umdepth/training/schedule.py
        - umdepth/training/student_step.py
        - umdepth/training/student_system.py
        - umdepth/training/teacher_step.py
        - artifacts/prepare_cityscapes
        - artifacts/train_teacher/model.pt
        - artifacts/train_baseline/${item}/seed0/model.pt  # training.cityscapes.init_student_from_kitti
      params:
        - data.cityscapes
        - data.synthetic.seed
        - data.synthetic.scene
        - data.synthetic.cityscapes
        - models
        - training.defaults
        - training.cityscapes
        - baselines.${item}
      outs:
        - artifacts/train_cityscapes_baseline/${item}/train_log.jsonl:
            persist: true
        - artifacts/train_cityscapes_baseline/${item}/model.pt:
            persist: true
        - artifacts/train_cityscapes_baseline/${item}/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
            persist: true
        - artifacts/train_cityscapes_baseline/${item}/metrics.json:
            persist: true
        - artifacts/train_cityscapes_baseline/${item}/train_log.csv:
            persist: true

  # ---- extra KITTI resolutions of Table I (report.extra_resolutions; none in the embedded profile) --
  train_teacher_hires:
    foreach: ${report.extra_resolutions}
    do:
      cmd: python -m pipelines.train_teacher --resolution ${item}
      deps:
        - pipelines/train_teacher.py
        - umdepth/__init__.py
        - umdepth/allocator.py
        - umdepth/atomic.py
        - umdepth/config
        - umdepth/data/__init__.py
        - umdepth/data/augment.py
        - umdepth/data/cityscapes.py
        - umdepth/data/depth_gt.py
        - umdepth/data/images.py
        - umdepth/data/kitti_calib.py
        - umdepth/data/kitti_odometry.py
        - umdepth/data/kitti_poses.py
        - umdepth/data/kitti_raw.py
        - umdepth/data/manifest.py
        - umdepth/data/splits.py
        - umdepth/data/synthetic/__init__.py
        - umdepth/data/synthetic/truth.py
        - umdepth/data/velodyne.py
        - umdepth/geometry
        - umdepth/lazy.py
        - umdepth/losses
        - umdepth/models/__init__.py
        - umdepth/models/bins.py
        - umdepth/models/build.py
        - umdepth/models/cost_volume.py
        - umdepth/models/depth_decoder.py
        - umdepth/models/encoders
        - umdepth/models/pbu_hrnet.py
        - umdepth/models/pose.py
        - umdepth/models/prompt.py
        - umdepth/models/refine.py
        - umdepth/models/scan.py
        - umdepth/models/scan_chunked.py
        - umdepth/models/student.py
        - umdepth/models/teacher.py
        - umdepth/models/uncertainty_head.py
        - umdepth/models/weights.py
        - umdepth/paths.py
        - umdepth/schema.py
        - umdepth/seeding.py
        - umdepth/stages/__init__.py
        - umdepth/stages/common.py
        - umdepth/stages/entry.py
        - umdepth/stages/identity.py
        - umdepth/stages/runs.py
        - umdepth/stages/sections.py
        - umdepth/stages/train.py
        - umdepth/tracking.py
        - umdepth/training/__init__.py
        - umdepth/training/checkpoint.py
        - umdepth/training/config.py
        - umdepth/training/data_order.py
        - umdepth/training/determinism.py
        - umdepth/training/distributed.py
        - umdepth/training/flow_cache.py
        - umdepth/training/loop.py
        - umdepth/training/precision.py
        - umdepth/training/progress.py
        - umdepth/training/schedule.py
        - umdepth/training/student_step.py
        - umdepth/training/student_system.py
        - umdepth/training/teacher_step.py
        - artifacts/prepare_kitti_raw
      params:
        - data.kitti_raw
        - data.synthetic
        - models.teacher
        - models.pose
        - training.defaults.train
        - training.defaults.augment
        - training.defaults.objective.terms
        - training.defaults.objective.weights.photometric
        - training.defaults.objective.weights.smoothness
        - training.defaults.objective.scales
        - training.defaults.objective.alpha
        - training.defaults.objective.ssim_window
        - training.defaults.objective.photometric_mask
        - training.defaults.objective.automask_noise
        - training.defaults.objective.smoothness_scale_decay
        - training.defaults.objective.padding_mode
        - training.teacher
      outs:
        - artifacts/train_teacher_${item}/train_log.jsonl:
            persist: true
        - artifacts/train_teacher_${item}/model.pt:
            persist: true
        - artifacts/train_teacher_${item}/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
            persist: true
        - artifacts/train_teacher_${item}/metrics.json:
            persist: true

  train_student_hires:
    matrix:
      res: ${report.extra_resolutions}
      seed: ${report.seeds}
    cmd: python -m pipelines.train_student student student --seed ${item.seed} --resolution ${item.res}
    deps:
      - pipelines/train_student.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_kitti_raw
      - artifacts/prepare_flow/kitti
      - artifacts/train_teacher_${item.res}/model.pt
    params:
      - data.kitti_raw
      - data.synthetic
      - models
      - flow_cache
      - training.defaults
      - training.student
    outs:
      - artifacts/train_hires/student_${item.res}/seed${item.seed}/train_log.jsonl:
          persist: true
      - artifacts/train_hires/student_${item.res}/seed${item.seed}/model.pt:
          persist: true
      - artifacts/train_hires/student_${item.res}/seed${item.seed}/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_hires/student_${item.res}/seed${item.seed}/metrics.json:
          persist: true

  train_baseline_hires:
    matrix:
      name: ${baseline_names}
      res: ${report.extra_resolutions}
      seed: ${report.seeds}
    cmd: python -m pipelines.train_student baseline ${item.name} --seed ${item.seed} --resolution ${item.res}
    deps:
      - pipelines/train_student.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models/__init__.py
      - umdepth/models/bins.py
      - umdepth/models/build.py
      - umdepth/models/cost_volume.py
      - umdepth/models/depth_decoder.py
      - umdepth/models/encoders
      - umdepth/models/pbu_hrnet.py
      - umdepth/models/pose.py
      - umdepth/models/prompt.py
      - umdepth/models/refine.py
      - umdepth/models/scan.py
      - umdepth/models/scan_chunked.py
      - umdepth/models/student.py
      - umdepth/models/teacher.py
      - umdepth/models/uncertainty_head.py
      - umdepth/models/weights.py
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/identity.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/stages/train.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_step.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - artifacts/prepare_kitti_raw
      - artifacts/train_teacher_${item.res}/model.pt
    params:
      - data.kitti_raw
      - data.synthetic
      - models
      - training.defaults
      - training.student
      - baselines.${item.name}
    outs:
      - artifacts/train_hires/${item.name}_${item.res}/seed${item.seed}/train_log.jsonl:
          persist: true
      - artifacts/train_hires/${item.name}_${item.res}/seed${item.seed}/model.pt:
          persist: true
      - artifacts/train_hires/${item.name}_${item.res}/seed${item.seed}/model.json:  # provenance of model.pt (commit, params hash, steps): model.pt holds the weights alone
          persist: true
      - artifacts/train_hires/${item.name}_${item.res}/seed${item.seed}/metrics.json:
          persist: true

  # ---- evaluation: one stage per model (and seed); metrics JSON = DVC metrics -------------------
  evaluate:
    foreach: ${evaluated}
    do:
      cmd: python -m pipelines.evaluate ${key}
      deps:
        - pipelines/evaluate.py
        - umdepth/__init__.py
        - umdepth/allocator.py
        - umdepth/atomic.py
        - umdepth/config
        - umdepth/data/__init__.py
        - umdepth/data/augment.py
        - umdepth/data/cityscapes.py
        - umdepth/data/depth_gt.py
        - umdepth/data/images.py
        - umdepth/data/kitti_calib.py
        - umdepth/data/kitti_odometry.py
        - umdepth/data/kitti_poses.py
        - umdepth/data/kitti_raw.py
        - umdepth/data/manifest.py
        - umdepth/data/oxts.py
        - umdepth/data/splits.py
        - umdepth/data/synthetic/__init__.py
        - umdepth/data/synthetic/truth.py
        - umdepth/data/velodyne.py
        - umdepth/evaluation/__init__.py
        - umdepth/evaluation/cli.py
        - umdepth/evaluation/depth_metrics.py
        - umdepth/evaluation/depth_protocol.py
        - umdepth/evaluation/errors.py
        - umdepth/evaluation/mechanisms.py
        - umdepth/evaluation/odometry.py
        - umdepth/evaluation/regions.py
        - umdepth/evaluation/uncertainty.py
        - umdepth/geometry
        - umdepth/lazy.py
        - umdepth/losses
        - umdepth/models
        - umdepth/paths.py
        - umdepth/schema.py
        - umdepth/seeding.py
        - umdepth/stages/__init__.py
        - umdepth/stages/common.py
        - umdepth/stages/entry.py
        - umdepth/stages/evaluate.py
        - umdepth/stages/runs.py
        - umdepth/stages/sections.py
        - umdepth/tracking.py
        - umdepth/training/__init__.py
        - umdepth/training/checkpoint.py
        - umdepth/training/config.py
        - umdepth/training/data_order.py
        - umdepth/training/determinism.py
        - umdepth/training/distributed.py
        - umdepth/training/flow_cache.py
        - umdepth/training/loop.py
        - umdepth/training/odometry_inference.py
        - umdepth/training/precision.py
        - umdepth/training/progress.py
        - umdepth/training/schedule.py
        - umdepth/training/student_system.py
        - umdepth/training/teacher_step.py
        - umdepth/training/validation.py
        - ${item.weights}
        - ${item.data}
      params:
        - evaluation
      outs:
        - artifacts/evaluate/${key}/${item.out}:
            persist: true
        - artifacts/evaluate/${key}/${item.metrics}:
            persist: true

  evaluate_student:
    matrix:
      seed: ${report.seeds}
    cmd: python -m pipelines.evaluate student --seed ${item.seed}
    deps:
      - pipelines/evaluate.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/oxts.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/evaluation/__init__.py
      - umdepth/evaluation/cli.py
      - umdepth/evaluation/depth_metrics.py
      - umdepth/evaluation/depth_protocol.py
      - umdepth/evaluation/errors.py
      - umdepth/evaluation/mechanisms.py
      - umdepth/evaluation/odometry.py
      - umdepth/evaluation/regions.py
      - umdepth/evaluation/uncertainty.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/evaluate.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/odometry_inference.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - umdepth/training/validation.py
      - artifacts/prepare_kitti_raw
      - artifacts/train_student/seed${item.seed}/model.pt
    params:
      - evaluation
    outs:
      - artifacts/evaluate/student@seed${item.seed}/predictions.npz:
          persist: true
      - artifacts/evaluate/student@seed${item.seed}/metrics.json:
          persist: true

  evaluate_baseline:
    matrix:
      name: ${baseline_names}
      seed: ${report.seeds}
    cmd: python -m pipelines.evaluate ${item.name} --seed ${item.seed}
    deps:
      - pipelines/evaluate.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/oxts.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/evaluation/__init__.py
      - umdepth/evaluation/cli.py
      - umdepth/evaluation/depth_metrics.py
      - umdepth/evaluation/depth_protocol.py
      - umdepth/evaluation/errors.py
      - umdepth/evaluation/mechanisms.py
      - umdepth/evaluation/odometry.py
      - umdepth/evaluation/regions.py
      - umdepth/evaluation/uncertainty.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/evaluate.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/odometry_inference.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - umdepth/training/validation.py
      - artifacts/prepare_kitti_raw
      - artifacts/train_baseline/${item.name}/seed${item.seed}/model.pt
    params:
      - evaluation
    outs:
      - artifacts/evaluate/${item.name}@seed${item.seed}/predictions.npz:
          persist: true
      - artifacts/evaluate/${item.name}@seed${item.seed}/metrics.json:
          persist: true

  evaluate_ablation:
    matrix:
      row: ${ablations}
      seed: ${report.seeds}
    cmd: python -m pipelines.evaluate ablation_${item.row} --seed ${item.seed}
    deps:
      - pipelines/evaluate.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/oxts.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/evaluation/__init__.py
      - umdepth/evaluation/cli.py
      - umdepth/evaluation/depth_metrics.py
      - umdepth/evaluation/depth_protocol.py
      - umdepth/evaluation/errors.py
      - umdepth/evaluation/mechanisms.py
      - umdepth/evaluation/odometry.py
      - umdepth/evaluation/regions.py
      - umdepth/evaluation/uncertainty.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/evaluate.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/odometry_inference.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - umdepth/training/validation.py
      - artifacts/prepare_kitti_raw
      - artifacts/train_ablation/${item.row}/seed${item.seed}/model.pt
    params:
      - evaluation
    outs:
      - artifacts/evaluate/ablation_${item.row}@seed${item.seed}/predictions.npz:
          persist: true
      - artifacts/evaluate/ablation_${item.row}@seed${item.seed}/metrics.json:
          persist: true

  evaluate_teacher_hires:
    foreach: ${report.extra_resolutions}
    do:
      cmd: python -m pipelines.evaluate teacher_${item}
      deps:
        - pipelines/evaluate.py
        - umdepth/__init__.py
        - umdepth/allocator.py
        - umdepth/atomic.py
        - umdepth/config
        - umdepth/data/__init__.py
        - umdepth/data/augment.py
        - umdepth/data/cityscapes.py
        - umdepth/data/depth_gt.py
        - umdepth/data/images.py
        - umdepth/data/kitti_calib.py
        - umdepth/data/kitti_odometry.py
        - umdepth/data/kitti_poses.py
        - umdepth/data/kitti_raw.py
        - umdepth/data/manifest.py
        - umdepth/data/oxts.py
        - umdepth/data/splits.py
        - umdepth/data/synthetic/__init__.py
        - umdepth/data/synthetic/truth.py
        - umdepth/data/velodyne.py
        - umdepth/evaluation/__init__.py
        - umdepth/evaluation/cli.py
        - umdepth/evaluation/depth_metrics.py
        - umdepth/evaluation/depth_protocol.py
        - umdepth/evaluation/errors.py
        - umdepth/evaluation/mechanisms.py
        - umdepth/evaluation/odometry.py
        - umdepth/evaluation/regions.py
        - umdepth/evaluation/uncertainty.py
        - umdepth/geometry
        - umdepth/lazy.py
        - umdepth/losses
        - umdepth/models
        - umdepth/paths.py
        - umdepth/schema.py
        - umdepth/seeding.py
        - umdepth/stages/__init__.py
        - umdepth/stages/common.py
        - umdepth/stages/entry.py
        - umdepth/stages/evaluate.py
        - umdepth/stages/runs.py
        - umdepth/stages/sections.py
        - umdepth/tracking.py
        - umdepth/training/__init__.py
        - umdepth/training/checkpoint.py
        - umdepth/training/config.py
        - umdepth/training/data_order.py
        - umdepth/training/determinism.py
        - umdepth/training/distributed.py
        - umdepth/training/flow_cache.py
        - umdepth/training/loop.py
        - umdepth/training/odometry_inference.py
        - umdepth/training/precision.py
        - umdepth/training/progress.py
        - umdepth/training/schedule.py
        - umdepth/training/student_system.py
        - umdepth/training/teacher_step.py
        - umdepth/training/validation.py
        - artifacts/prepare_kitti_raw
        - artifacts/train_teacher_${item}/model.pt
      params:
        - evaluation
      outs:
        - artifacts/evaluate/teacher_${item}/predictions.npz:
            persist: true
        - artifacts/evaluate/teacher_${item}/metrics.json:
            persist: true

  evaluate_hires:
    matrix:
      model: [student, manydepth]
      res: ${report.extra_resolutions}
      seed: ${report.seeds}
    cmd: python -m pipelines.evaluate ${item.model}_${item.res} --seed ${item.seed}
    deps:
      - pipelines/evaluate.py
      - umdepth/__init__.py
      - umdepth/allocator.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/augment.py
      - umdepth/data/cityscapes.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_calib.py
      - umdepth/data/kitti_odometry.py
      - umdepth/data/kitti_poses.py
      - umdepth/data/kitti_raw.py
      - umdepth/data/manifest.py
      - umdepth/data/oxts.py
      - umdepth/data/splits.py
      - umdepth/data/synthetic/__init__.py
      - umdepth/data/synthetic/truth.py
      - umdepth/data/velodyne.py
      - umdepth/evaluation/__init__.py
      - umdepth/evaluation/cli.py
      - umdepth/evaluation/depth_metrics.py
      - umdepth/evaluation/depth_protocol.py
      - umdepth/evaluation/errors.py
      - umdepth/evaluation/mechanisms.py
      - umdepth/evaluation/odometry.py
      - umdepth/evaluation/regions.py
      - umdepth/evaluation/uncertainty.py
      - umdepth/geometry
      - umdepth/lazy.py
      - umdepth/losses
      - umdepth/models
      - umdepth/paths.py
      - umdepth/schema.py
      - umdepth/seeding.py
      - umdepth/stages/__init__.py
      - umdepth/stages/common.py
      - umdepth/stages/entry.py
      - umdepth/stages/evaluate.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/tracking.py
      - umdepth/training/__init__.py
      - umdepth/training/checkpoint.py
      - umdepth/training/config.py
      - umdepth/training/data_order.py
      - umdepth/training/determinism.py
      - umdepth/training/distributed.py
      - umdepth/training/flow_cache.py
      - umdepth/training/loop.py
      - umdepth/training/odometry_inference.py
      - umdepth/training/precision.py
      - umdepth/training/progress.py
      - umdepth/training/schedule.py
      - umdepth/training/student_system.py
      - umdepth/training/teacher_step.py
      - umdepth/training/validation.py
      - artifacts/prepare_kitti_raw
      - artifacts/train_hires/${item.model}_${item.res}/seed${item.seed}/model.pt
    params:
      - evaluation
    outs:
      - artifacts/evaluate/${item.model}_${item.res}@seed${item.seed}/predictions.npz:
          persist: true
      - artifacts/evaluate/${item.model}_${item.res}@seed${item.seed}/metrics.json:
          persist: true

  # ---- the report: Tables I-IV, figures, README (explicit outs: reports/benchmarks*.json lives there too)
  report:
    cmd: python -m pipelines.report
    deps:
      - pipelines/report.py
      - umdepth/__init__.py
      - umdepth/atomic.py
      - umdepth/config
      - umdepth/data/__init__.py
      - umdepth/data/depth_gt.py
      - umdepth/data/images.py
      - umdepth/data/kitti_poses.py
      - umdepth/evaluation/__init__.py
      - umdepth/evaluation/cli.py
      - umdepth/evaluation/depth_metrics.py
      - umdepth/evaluation/depth_protocol.py
      - umdepth/evaluation/errors.py
      - umdepth/evaluation/odometry.py
      - umdepth/evaluation/uncertainty.py
      - umdepth/lazy.py
      - umdepth/paths.py
      - umdepth/reporting/__init__.py
      - umdepth/reporting/artifacts.py
      - umdepth/reporting/build.py
      - umdepth/reporting/claims.py
      - umdepth/reporting/comoving_figure.py
      - umdepth/reporting/figures.py
      - umdepth/reporting/headline.py
      - umdepth/reporting/latex_pdf.py
      - umdepth/reporting/map_figures.py
      - umdepth/reporting/mapping.py
      - umdepth/reporting/mechanisms_table.py
      - umdepth/reporting/paper_tex.py
      - umdepth/reporting/plot_data.py
      - umdepth/reporting/published.py
      - umdepth/reporting/published_tables.yaml
      - umdepth/reporting/resolve.py
      - umdepth/reporting/seeds.py
      - umdepth/reporting/tables.py
      - umdepth/schema.py
      - umdepth/stages/__init__.py
      - umdepth/stages/entry.py
      - umdepth/stages/report.py
      - umdepth/stages/runs.py
      - umdepth/stages/sections.py
      - umdepth/tracking.py
      - artifacts/evaluate
      - artifacts/train_teacher/train_log.jsonl
      - artifacts/train_student
      - artifacts/train_baseline
      - artifacts/train_ablation
      - artifacts/train_odometry/train_log.jsonl
      - artifacts/train_cityscapes/train_log.jsonl
      - artifacts/train_cityscapes_baseline
    params:
      - report
    outs:
      - reports/tables.md:
          persist: true
      - reports/tables.tex:
          persist: true
      - reports/tables.csv:
          persist: true
      - reports/README.md:
          persist: true
      - reports/mapping.yaml:
          persist: true
      - reports/figures:
          persist: true
      - reports/plots:  # dvc plots data: rows.json and the training curves per model family (plot_data.py)
          persist: true
    metrics:
      # the only metrics file: the headline numbers of every row (per seed and mean), committed as the
      # reference `dvc metrics diff` and `dvc exp show` compare against; the per-artifact JSONs stay outputs
      - reports/metrics.json:
          cache: false
          persist: true

# One chart per model family (their total losses share no scale), the Table IV rows on their common
# photometric term, validation, and the measured rows; by_run (.dvc/plots/by_run.json) colours by run.
plots:
  - reports/plots/loss_teacher.csv:
      title: "Monodepth2-like teacher: training loss (total)"
      template: by_run
      x: step
      y: value
      x_label: step
      y_label: loss (total)
  - reports/plots/loss_manydepth.csv:
      title: "ManyDepth-like runs: training loss (total)"
      template: by_run
      x: step
      y: value
      x_label: step
      y_label: loss (total)
  - reports/plots/loss_umdepth.csv:
      title: "UM-Depth runs (every seed, Odometry, Cityscapes): training loss (total)"
      template: by_run
      x: step
      y: value
      x_label: step
      y_label: loss (total, negative by eq. 16)
  - reports/plots/loss_table_iv.csv:
      title: "Table IV rows: photometric term (their totals differ by the terms each row has)"
      template: by_run
      x: step
      y: value
      x_label: step
      y_label: photometric loss
  - reports/plots/val_abs_rel.csv:
      title: "Validation Abs Rel during training (step 0 = untrained)"
      template: by_run
      x: step
      y: value
      x_label: step
      y_label: Abs Rel (val split)
  - reports/plots/rows.json:
      title: Abs Rel per measured row (all tables)
      template: bar_horizontal
      x: abs_rel
      y: row
      x_label: Abs Rel
      y_label: row

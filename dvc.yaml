# The paper as one `dvc repro`. Each stage is a thin entry in pipelines/; its `deps` list the
# library folders it imports (DVC cannot see Python imports) and its `params` the keys it reads.
# Rendered/prepared datasets are `persist: true`: DVC must not delete a prepared dataset before a
# re-run (a failing re-run would otherwise destroy what was already there); the writers are
# idempotent and refuse to mix configs.
stages:
  prepare_kitti_raw:
    cmd: python pipelines/prepare_kitti_raw.py
    deps:
      - pipelines/prepare_kitti_raw.py
      - umdepth/data
      - umdepth/commands/prepare_cmd.py
      - umdepth/config.py
      - umdepth/schema.py
    params:
      - data.kitti_raw
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.kitti_raw
    outs:
      - artifacts/prepare_kitti_raw:
          persist: true

  prepare_odometry:
    cmd: python pipelines/prepare_odometry.py
    deps:
      - pipelines/prepare_odometry.py
      - umdepth/data
      - umdepth/commands/prepare_cmd.py
      - umdepth/config.py
      - umdepth/schema.py
    params:
      - data.odometry
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.odometry
    outs:
      - artifacts/prepare_odometry:
          persist: true

  prepare_cityscapes:
    cmd: python pipelines/prepare_cityscapes.py
    deps:
      - pipelines/prepare_cityscapes.py
      - umdepth/data
      - umdepth/commands/prepare_cmd.py
      - umdepth/config.py
      - umdepth/schema.py
    params:
      - data.cityscapes
      - data.synthetic.seed
      - data.synthetic.scene
      - data.synthetic.cityscapes
    outs:
      - artifacts/prepare_cityscapes:
          persist: true

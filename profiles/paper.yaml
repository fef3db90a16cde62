# The paper's setting: real KITTI raw (Eigen split, Zhou et al. frames), KITTI Odometry and
# Cityscapes. Put the datasets (and the split files, which are not shipped) at these paths or edit
# them after `umdepth config apply-profile paper`.
data:
  kitti_raw:
    source: real
    root: data/kitti_raw
    train_split: data/splits/eigen_zhou/train_files.txt
    val_split: data/splits/eigen_zhou/val_files.txt
    test_split: data/splits/eigen/test_files.txt
    img_ext: jpg
  odometry:
    source: real
    root: data/kitti_odometry
  cityscapes:
    source: real
    root: data/cityscapes
    test_split_file: data/splits/cityscapes/test_files.txt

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
# Architectures (paper, Implementation Details): ResNet18 teacher and pose net, GroupMamba-Tiny student
# with PBU-HRNet at the paper's widths, RPKNet optical flow. ImageNet weights are loaded from the paths
# below (not shipped; no downloads): put the checkpoints there or edit the paths.
models:
  teacher:
    encoder: {name: resnet18, width: 1.0, weights: data/weights/resnet18_imagenet.pth}
    decoder_channels: [16, 32, 64, 128, 256]
  pose:
    encoder: {name: resnet18, width: 1.0, num_input_images: 2, weights: data/weights/resnet18_imagenet.pth}
    hidden_channels: 256
    output_scale: 0.01
  student:
    encoder: {name: groupmamba_tiny, weights: data/weights/groupmamba_tiny_imagenet.pth}
    # The paper's bins are fixed over [0.1, 100], but a self-supervised depth has the scale of the pose
    # net's translations, not metres: the bins span the cost volume's adaptive range, which tracks the
    # teacher's depth (over [0.1, 100] a teacher spanning 0.11-0.61 fell wholly in bin 0 and the student
    # collapsed to one depth; docs/decisions.md, "Bin widths, count and range").
    pbu: {channels: [16, 32, 64, 128, 256, 256], uncertainty_detach: false, bin_range: cost_volume, n_bins: 128, bin_width_hidden: 256, bin_logit_hidden: 64, refine_hidden: 32}
    plain_channels: [16, 32, 64, 128, 256]
  flow: {method: rpknet, rpknet_weights: data/weights/rpknet-kitti.ckpt, device: cuda}
# the paper's motion mask: tau = the image mean of ||F - F_hat|| (eq. (12)), flow at the training size
flow_cache: {workers: 8, resolution: train}
# Adam 1e-4, batch 12, 20 epochs (5 on Cityscapes), lr x0.1 for the last quarter, teacher + pose frozen
# from epoch 15 of 20 (ManyDepth), 640x192 KITTI / KITTI Odometry, 416x128 Cityscapes.
# bf16 autocast + channels_last (weights, gradients and Adam in fp32): the fastest training step measured
# at 192x640 (docs/decisions.md, "The paper profile trains in bf16"); the profile paper-fp32 is this one in exact fp32.
training:
  defaults:
    train: {epochs: 20, max_steps: null, batch_size: 12, lr: 0.0001, teacher_lr: null, freeze_at: 0.75, checkpoint_every: 2000, log_every: 50, val_every: 5000, threads: 8, num_workers: 8, progress: true, precision: bf16, channels_last: true}
  teacher:
    height: 192
    width: 640
    train: {freeze_at: null}
    validation: {max_items: 1000, batch_size: 12}
  student:
    height: 192
    width: 640
    step: {motion_threshold: paper}
    validation: {max_items: 1000, batch_size: 12}
  odometry:
    height: 192
    width: 640
    step: {motion_threshold: paper}
    train: {val_every: null}
  cityscapes:
    height: 128
    width: 416
    init_student_from_kitti: false  # the paper trains Cityscapes from the ImageNet weights
    step: {motion_threshold: paper}
    train: {epochs: 5, val_every: null}
# Table IV rows at the paper's widths (the ResNet34 encoder with its ImageNet weights).
ablations:
  no_flow: {model: {}, terms: [photometric, smoothness, consistency, uncertainty]}
  no_uncertainty: {model: {pbu: {refine: false, uncertainty: false}}, terms: [photometric, smoothness, consistency, triplet]}
  uncertainty_no_refine: {model: {pbu: {refine: false}}, terms: [photometric, smoothness, consistency, triplet, uncertainty]}
  no_prompt: {model: {pbu: {prompt: false}}, terms: [photometric, smoothness, consistency, triplet, uncertainty]}
  resnet34:
    model: {encoder: {name: resnet34, width: 1.0, weights: data/weights/resnet34_imagenet.pth, stem_channels: null, dims: null, depths: null, mlp_ratios: null}}
    terms: [photometric, smoothness, consistency, triplet, uncertainty]
baselines:
  manydepth:
    model: {decoder: plain, encoder: {name: resnet18, width: 1.0, weights: data/weights/resnet18_imagenet.pth, stem_channels: null, dims: null, depths: null, mlp_ratios: null}}
    terms: [photometric, smoothness, consistency]
evaluation:
  batch_size: 12
  device: auto
# Rows name the real datasets; Table I also trains at 1024x320; three seeds of every compared row
# (`dvc exp run -S 'report.seeds=[0]'` for one run each, as the paper).
report:
  kitti_dataset: KITTI Eigen
  cityscapes_dataset: Cityscapes
  odometry_dataset: KITTI Odometry
  extra_resolutions: [1024x320]
  seeds: [0, 1, 2]

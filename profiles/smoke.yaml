# CI smoke profile: the smallest world that still exercises every stage.
data:
  synthetic:
    kitti_raw: {drives_per_date: 2, frames_per_drive: 8, dates: ["2011_09_26"], test_drives: 1, width: 160, height: 48}
    odometry: {train_frames: 6, test_frames: 40, min_test_path_m: 0.0, width: 160, height: 48}
    cityscapes: {train_cities: ["aachen"], val_cities: [], test_cities: ["berlin"], sequences_per_city: 1, frames_per_sequence: 22, width: 192, height: 96}

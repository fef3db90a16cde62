# Published numbers of the UM-Depth paper (LaTeX source: shared/paper/um-depth.tex), typed in ONCE here.
#
# Every number is a string exactly as printed (trailing zeros kept; "-" = not reported, written null).
# tests/test_reporting.py parses the paper's tabular source and checks every row of this file against it:
# method name, training flags, resolution and each value. Nothing else in umdepth types a published number.
#
# Per table: id (the paper's roman numeral, tables numbered in source order), label (the LaTeX \label),
# columns (ids of umdepth.reporting.mapping.TABLES[id].columns, in the paper's column order).
# Per row: method (as printed, markup stripped), display (optional: how our report names it), train (the
# M/S/F flags as printed: M multi-frame, S semantic guidance, F optical flow), data (the dataset the row
# is evaluated on), resolution (WxH as printed; null where the paper prints none), values (as printed),
# source (where the row is in the paper).
paper: "UM-Depth: Uncertainty Masked Self-Supervised Monocular Depth Estimation with Visual Odometry"
tables:
  - id: "I"
    label: tab:kitti_results_main
    title: "KITTI, Eigen split (self-supervised monocular depth)"
    columns: [abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3]
    rows:
      - {method: Ranjan, train: "F", data: KITTI Eigen, resolution: 832x256, values: ["0.148", "1.149", "5.464", "0.226", "0.815", "0.935", "0.973"], source: "Table I, row 'Ranjan' (832x256)"}
      - {method: EPC++, train: "F", data: KITTI Eigen, resolution: 832x256, values: ["0.141", "1.029", "5.350", "0.216", "0.815", "0.942", "0.976"], source: "Table I, row 'EPC++' (832x256)"}
      - {method: SC-Depth, train: "", data: KITTI Eigen, resolution: 832x256, values: ["0.114", "0.813", "4.706", "0.191", "0.873", "0.960", "0.982"], source: "Table I, row 'SC-Depth' (832x256)"}
      - {method: Monodepth2, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.115", "0.903", "4.863", "0.193", "0.877", "0.959", "0.981"], source: "Table I, row 'Monodepth2' (640x192)"}
      - {method: Packnet-SFM, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.111", "0.785", "4.601", "0.189", "0.878", "0.960", "0.982"], source: "Table I, row 'Packnet-SFM' (640x192)"}
      - {method: Patil, train: "M", data: KITTI Eigen, resolution: 640x192, values: ["0.111", "0.821", "4.650", "0.187", "0.883", "0.961", "0.982"], source: "Table I, row 'Patil' (640x192)"}
      - {method: HR-Depth, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.107", "0.785", "4.612", "0.185", "0.887", "0.962", "0.982"], source: "Table I, row 'HR-Depth' (640x192)"}
      - {method: FeatDepth, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.104", "0.729", "4.481", "0.179", "0.893", "0.965", "0.984"], source: "Table I, row 'FeatDepth' (640x192)"}
      - {method: DIFFNet, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.102", "0.764", "4.483", "0.180", "0.896", "0.965", "0.983"], source: "Table I, row 'DIFFNet' (640x192)"}
      - {method: Guizilini, train: "S", data: KITTI Eigen, resolution: 640x192, values: ["0.102", "0.698", "4.381", "0.178", "0.896", "0.964", "0.984"], source: "Table I, row 'Guizilini' (640x192)"}
      - {method: FSRE-Depth, train: "M S", data: KITTI Eigen, resolution: 640x192, values: ["0.102", "0.675", "4.393", "0.178", "0.893", "0.966", "0.984"], source: "Table I, row 'FSRE-Depth' (640x192)"}
      - {method: MonoViT, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.099", "0.708", "4.372", "0.175", "0.900", "0.967", "0.984"], source: "Table I, row 'MonoViT' (640x192)"}
      - {method: ManyDepth, train: "M", data: KITTI Eigen, resolution: 640x192, values: ["0.098", "0.770", "4.459", "0.176", "0.900", "0.965", "0.983"], source: "Table I, row 'ManyDepth' (640x192)"}
      - {method: DCPI-Depth, train: "M F", data: KITTI Eigen, resolution: 640x192, values: ["0.095", "0.662", "4.274", "0.170", "0.902", "0.967", "0.985"], source: "Table I, row 'DCPI-Depth' (640x192)"}
      - {method: TriDepth, train: "M S", data: KITTI Eigen, resolution: 640x192, values: ["0.093", "0.665", "4.272", "0.172", "0.907", "0.967", "0.984"], source: "Table I, row 'TriDepth' (640x192)"}
      - {method: Ours, display: "UM-Depth (paper)", train: "M F", data: KITTI Eigen, resolution: 640x192, values: ["0.089", "0.667", "4.147", "0.166", "0.915", "0.969", "0.985"], source: "Table I, row 'Ours' (640x192)"}
      - {method: Packnet-SFM, train: "", data: KITTI Eigen, resolution: 1280x384, values: ["0.107", "0.802", "4.538", "0.186", "0.889", "0.962", "0.981"], source: "Table I, row 'Packnet-SFM' (1280x384)"}
      - {method: Guizilini, train: "S", data: KITTI Eigen, resolution: 1280x384, values: ["0.100", "0.761", "4.270", "0.175", "0.902", "0.965", "0.982"], source: "Table I, row 'Guizilini' (1280x384)"}
      - {method: Monodepth2, train: "", data: KITTI Eigen, resolution: 1024x320, values: ["0.115", "0.882", "4.701", "0.190", "0.879", "0.961", "0.982"], source: "Table I, row 'Monodepth2' (1024x320)"}
      - {method: DevNet, train: "", data: KITTI Eigen, resolution: 1024x320, values: ["0.103", "0.713", "4.459", "0.177", "0.890", "0.965", "0.982"], source: "Table I, row 'DevNet' (1024x320)"}
      - {method: HR-Depth, train: "", data: KITTI Eigen, resolution: 1024x320, values: ["0.101", "0.716", "4.395", "0.179", "0.899", "0.966", "0.983"], source: "Table I, row 'HR-Depth' (1024x320)"}
      - {method: DIFFNet, train: "", data: KITTI Eigen, resolution: 1024x320, values: ["0.097", "0.722", "4.345", "0.174", "0.907", "0.967", "0.984"], source: "Table I, row 'DIFFNet' (1024x320)"}
      - {method: MonoViT, train: "", data: KITTI Eigen, resolution: 1024x320, values: ["0.094", "0.682", "4.200", "0.170", "0.912", "0.969", "0.984"], source: "Table I, row 'MonoViT' (1024x320)"}
      - {method: ManyDepth, train: "M", data: KITTI Eigen, resolution: 1024x320, values: ["0.091", "0.694", "4.245", "0.171", "0.911", "0.968", "0.983"], source: "Table I, row 'ManyDepth' (1024x320)"}
      - {method: DCPI-Depth, train: "M F", data: KITTI Eigen, resolution: 1024x320, values: ["0.090", "0.655", "4.113", "0.167", "0.914", "0.969", "0.985"], source: "Table I, row 'DCPI-Depth' (1024x320)"}
      - {method: Ours, display: "UM-Depth (paper)", train: "M F", data: KITTI Eigen, resolution: 1024x320, values: ["0.089", "0.646", "4.088", "0.167", "0.913", "0.970", "0.985"], source: "Table I, row 'Ours' (1024x320)"}

  - id: "II"
    label: tab:city_results_main
    title: "Cityscapes (self-supervised monocular depth)"
    columns: [abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3]
    rows:
      - {method: InstaDM, train: "S", data: Cityscapes, resolution: 832x256, values: ["0.111", "1.158", "6.437", "0.182", "0.868", "0.961", "0.983"], source: "Table II, row 'InstaDM'"}
      - {method: Pilzer, train: "S", data: Cityscapes, resolution: 512x256, values: ["0.240", "4.264", "8.049", "0.334", "0.710", "0.871", "0.937"], source: "Table II, row 'Pilzer'"}
      - {method: Monodepth2, train: "", data: Cityscapes, resolution: 416x128, values: ["0.129", "1.569", "6.876", "0.187", "0.849", "0.957", "0.983"], source: "Table II, row 'Monodepth2'"}
      - {method: Struct2Depth, train: "M", data: Cityscapes, resolution: 416x128, values: ["0.151", "2.492", "7.024", "0.202", "0.826", "0.937", "0.972"], source: "Table II, row 'Struct2Depth'"}
      - {method: Videos in the Wild, train: "", data: Cityscapes, resolution: 416x128, values: ["0.127", "1.330", "6.960", "0.195", "0.830", "0.947", "0.981"], source: "Table II, row 'Videos in the Wild'"}
      - {method: Li, train: "", data: Cityscapes, resolution: 416x128, values: ["0.119", "1.290", "6.980", "0.190", "0.846", "0.952", "0.982"], source: "Table II, row 'Li'"}
      - {method: ManyDepth, train: "M", data: Cityscapes, resolution: 416x128, values: ["0.114", "1.193", "6.223", "0.170", "0.875", "0.967", "0.989"], source: "Table II, row 'ManyDepth'"}
      - {method: Ours, display: "UM-Depth (paper)", train: "M F", data: Cityscapes, resolution: 416x128, values: ["0.116", "1.007", "5.872", "0.163", "0.877", "0.974", "0.992"], source: "Table II, row 'Ours'"}

  - id: "III"
    label: tab:kitti_vo_results
    title: "KITTI Odometry, sequences 09 and 10 (visual odometry)"
    columns: [09.t_err, 09.r_err, 09.ate, 10.t_err, 10.r_err, 10.ate]
    rows:
      - {method: SfMLearner, train: "", data: KITTI Odometry, resolution: null, values: ["19.15", "6.82", "77.79", "40.40", "17.69", "67.34"], source: "Table III, row 'SfMLearner'"}
      - {method: GeoNet, train: "", data: KITTI Odometry, resolution: null, values: ["28.72", "9.80", "158.45", "23.90", "9.00", "43.04"], source: "Table III, row 'GeoNet'"}
      - {method: DeepMatchVO, train: "", data: KITTI Odometry, resolution: null, values: ["9.91", "3.80", "27.08", "12.18", "5.90", "24.44"], source: "Table III, row 'DeepMatchVO'"}
      - {method: Monodepth2, train: "", data: KITTI Odometry, resolution: null, values: ["36.70", "16.36", "99.14", "49.71", "25.08", "86.94"], source: "Table III, row 'Monodepth2'"}
      - {method: SC-Depth, train: "", data: KITTI Odometry, resolution: null, values: ["12.16", "4.01", "58.79", "12.23", "6.20", "16.42"], source: "Table III, row 'SC-Depth'"}
      - {method: FeatDepth, train: "", data: KITTI Odometry, resolution: null, values: ["8.75", "2.11", null, "10.67", "4.91", null], source: "Table III, row 'FeatDepth'"}
      - {method: UM-Depth (Ours), display: "UM-Depth (paper)", train: "", data: KITTI Odometry, resolution: null, values: ["4.90", "1.75", "12.47", "7.49", "2.33", "11.93"], source: "Table III, row 'UM-Depth (Ours)'"}

  - id: "IV"
    label: tab:ablation_xyz
    title: "Ablation study on KITTI (Eigen split)"
    columns: [abs_rel, sq_rel, rmse, rmse_log]
    # The table prints no resolution; Section IV-E says the ablations use one.
    resolution_source: "input resolution of 192×640"
    rows:
      - {method: w/o Optical Flow, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.094", "0.645", "4.161", "0.170"], source: "Table IV, row 'w/o Optical Flow'"}
      - {method: w/o Uncertainty (no refine), train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.091", "0.702", "4.227", "0.171"], source: "Table IV, row 'w/o Uncertainty (no refine)'"}
      - {method: w/ Uncertainty (no refine), train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.091", "0.681", "4.216", "0.167"], source: "Table IV, row 'w/ Uncertainty (no refine)'"}
      - {method: w/o Prompt, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.091", "0.688", "4.245", "0.170"], source: "Table IV, row 'w/o Prompt'"}
      - {method: w/ ResNet34 Encoder, train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.095", "0.707", "4.344", "0.174"], source: "Table IV, row 'w/ ResNet34 Encoder'"}
      - {method: UM-Depth (Ours), display: "UM-Depth (paper)", train: "", data: KITTI Eigen, resolution: 640x192, values: ["0.089", "0.667", "4.147", "0.166"], source: "Table IV, row 'UM-Depth (Ours)'"}

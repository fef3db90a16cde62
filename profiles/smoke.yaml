# CI smoke profile: the smallest world and the smallest networks that still exercise every stage
# (a few training steps each; the numbers mean nothing, the plumbing is what is checked).
# Apply with `umdepth config apply-profile smoke`; tests/test_pipeline_smoke.py runs the whole graph.
data:
  synthetic:
    kitti_raw: {drives_per_date: 3, frames_per_drive: 8, dates: ["2011_09_26"], test_drives: 1, width: 160, height: 48, val_fraction: 0.2}
    odometry: {train_frames: 6, test_frames: 40, min_test_path_m: 0.0, width: 160, height: 48}
    cityscapes: {train_cities: ["aachen"], val_cities: [], test_cities: ["berlin"], sequences_per_city: 1, frames_per_sequence: 22, width: 192, height: 96}
models:
  teacher: {encoder: {name: resnet18, width: 0.0625}, decoder_channels: [4, 4, 8, 8, 16]}
  pose: {encoder: {name: resnet18, width: 0.0625, num_input_images: 2}, hidden_channels: 8}
  student:
    encoder: {name: groupmamba, stem_channels: 8, dims: [16, 16, 16, 16], depths: [1, 1, 1, 1]}
    pbu: {channels: [4, 4, 8, 8, 8, 8], n_bins: 8, bin_width_hidden: 8, bin_logit_hidden: 8, prompt_size: [2, 4], refine_hidden: 4}
    plain_channels: [4, 4, 8, 8, 16]
    cost_volume: {num_depth_bins: 8}
  flow: {dis_preset: ultrafast}
training:
  defaults:
    train: {max_steps: 2, batch_size: 2, checkpoint_every: 1, log_every: 1, val_every: null, threads: 1}
  teacher:
    height: 64
    width: 128
    train: {epochs: 1, max_steps: 3, checkpoint_every: 2, val_every: 2}
    validation: {max_items: 2, batch_size: 2}
  student:
    height: 64
    width: 128
    validation: {max_items: 2, batch_size: 2}
  odometry: {height: 64, width: 128}
  cityscapes: {height: 64, width: 128}
# Mappings of rows are replaced as a whole: every row is listed (the ResNet rows at the smoke width).
ablations:
  no_flow: {model: {}, terms: [photometric, smoothness, consistency, uncertainty]}
  no_uncertainty: {model: {pbu: {refine: false, uncertainty: false}}, terms: [photometric, smoothness, consistency, triplet]}
  uncertainty_no_refine: {model: {pbu: {refine: false}}, terms: [photometric, smoothness, consistency, triplet, uncertainty]}
  no_prompt: {model: {pbu: {prompt: false}}, terms: [photometric, smoothness, consistency, triplet, uncertainty]}
  resnet34:
    model: {encoder: {name: resnet34, width: 0.0625, stem_channels: null, dims: null, depths: null, mlp_ratios: null}}
    terms: [photometric, smoothness, consistency, triplet, uncertainty]
baselines:
  manydepth:
    model: {decoder: plain, encoder: {name: resnet18, width: 0.0625, stem_channels: null, dims: null, depths: null, mlp_ratios: null}}
    terms: [photometric, smoothness, consistency]
evaluation:
  odometry: {segment_lengths: [5.0, 10.0], step_frames: 5}
  batch_size: 2
  figure_images: 3
  sparsification: {n_intervals: 10}
report:
  seeds: [0]  # one run per compared row (as the embedded default; `-S report.seeds=[0,1]` for Table IV verdicts)

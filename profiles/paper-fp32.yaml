# The paper profile with every training run in exact fp32, contiguous (for bit-level comparisons between
# runs or machines; bf16 autocast rounds differently on other kernels / ISAs). Everything else is paper's.
# Apply with `umdepth config apply-profile paper-fp32`.
extends: paper
training:
  teacher: {train: {precision: fp32, channels_last: false}}
  student: {train: {precision: fp32, channels_last: false}}
  odometry: {train: {precision: fp32, channels_last: false}}
  cityscapes: {train: {precision: fp32, channels_last: false}}

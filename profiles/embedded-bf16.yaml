# The embedded default with every training run in bf16 autocast + channels_last (weights, gradients and Adam
# in fp32), for CPUs with native bf16 (AMX or AVX512-BF16: `grep -o 'amx_bf16\|avx512_bf16' /proc/cpuinfo`)
# and GPUs. There the training steps were 1.20-1.33x faster than fp32 (one process per variant, session 5;
# docs/decisions.md); elsewhere bf16 is emulated and slower. The default stays fp32: its tables then come out
# the same on any machine with the same ISA. Apply with `umdepth config apply-profile embedded-bf16`.
extends: embedded
training:
  teacher: {train: {precision: bf16, channels_last: true}}
  student: {train: {precision: bf16, channels_last: true}}
  odometry: {train: {precision: bf16, channels_last: true}}
  cityscapes: {train: {precision: bf16, channels_last: true}}

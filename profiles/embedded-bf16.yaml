# The embedded default with every training run in bf16 autocast + channels_last (weights, gradients and Adam
# in fp32), for CPUs with native bf16 (AMX or AVX512-BF16: `grep -o 'amx_bf16\|avx512_bf16' /proc/cpuinfo`)
# and GPUs. There the training stages took 1.13-1.35x less time than in fp32 with val abs_rel within the seed
# spread (three seeds each; docs/performance.md, "bf16 at the embedded size"); elsewhere bf16 is emulated and slower. The default
# stays fp32: its tables then come out the same on any machine with the same ISA.
# Apply with `umdepth config apply-profile embedded-bf16`.
extends: embedded
training:
  defaults: {train: {precision: bf16, channels_last: true}}

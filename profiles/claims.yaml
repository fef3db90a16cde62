# The embedded world and budgets with three seeds of every compared row (the student, the ManyDepth-like
# baseline and each Table IV row), so that the report's Claims and Table IV give verdicts instead of "unknown".
# The seed-0 runs are those of the embedded default: `dvc exp run -S 'report.seeds=[0,1,2]'` on a reproduced
# embedded graph trains only seeds 1 and 2. Its committed report: docs/results/.
# Apply with `umdepth config apply-profile claims`.
extends: embedded
report:
  seeds: [0, 1, 2]

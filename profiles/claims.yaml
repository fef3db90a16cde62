# The embedded world with three seeds of every compared row (the student, the ManyDepth-like baseline and each
# Table IV row), so that the report's Claims and Table IV give verdicts instead of "unknown", and twice the
# embedded students' budget: 160 steps (lr x0.1 after step 120). The learning curves behind that budget are in
# docs/results/README.md: at lr 1e-3 the rows with the uncertainty term (eq. (16)) are best at step 40-80 and get
# worse after it, the rows without it plateau from step ~160, so the gap between them is open from 160 steps on.
# The teacher, odometry and Cityscapes runs keep the embedded budgets (the teacher is flat over its last 100 of
# 306 steps). Its committed report: docs/results/. Apply with `umdepth config apply-profile claims`.
extends: embedded
training:
  student:
    train:
      epochs: 4
      max_steps: 160
report:
  seeds: [0, 1, 2]

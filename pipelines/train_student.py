"""DVC stages `train_student@<seed>`, `train_baseline@<name>-<seed>`, `train_ablation@<row>-<seed>` (+ hires):
see :mod:`umdepth.stages.train`."""

import argparse

from umdepth.stages.entry import run_stage

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("kind", choices=("student", "baseline", "ablation"))
    p.add_argument("name", help="student | the baseline (baselines.<name>) | the ablation row (ablations.<row>)")
    p.add_argument("--seed", type=int, required=True, help="one of report.seeds")
    p.add_argument("--resolution", default=None, help="an extra KITTI resolution WxH (report.extra_resolutions)")
    a = p.parse_args()

    def main() -> None:
        from umdepth.config import load_params
        from umdepth.stages.train import run_train_student

        run_train_student(load_params(), kind=a.kind, name=a.name, seed=a.seed, resolution=a.resolution)

    run_stage(
        (f"train_student@{a.seed}" if a.kind == "student" else f"train_{a.kind}@{a.name}-{a.seed}")
        + (f" ({a.resolution})" if a.resolution else ""),
        main,
    )

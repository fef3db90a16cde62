"""DVC stage `train_teacher` (and `train_teacher_hires@<WxH>`): see :mod:`umdepth.stages.train`."""

import argparse

from umdepth.stages.entry import run_stage

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--resolution", default=None, help="an extra KITTI resolution WxH (report.extra_resolutions)")
    a = p.parse_args()

    def main() -> None:
        from umdepth.config import load_params
        from umdepth.stages.train import run_train_teacher

        run_train_teacher(load_params(), resolution=a.resolution)

    run_stage("train_teacher" if a.resolution is None else f"train_teacher_hires@{a.resolution}", main)

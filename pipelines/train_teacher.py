"""DVC stage `train_teacher` (and `train_teacher_hires@<WxH>`): see :mod:`umdepth.stages.train`."""

import argparse

from umdepth.config import load_params
from umdepth.stages.train import run_train_teacher

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--resolution", default=None, help="an extra KITTI resolution WxH (report.extra_resolutions)")
    run_train_teacher(load_params(), resolution=p.parse_args().resolution)

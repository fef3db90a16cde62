"""DVC stage `prepare_flow@<set>` (kitti, odometry, cityscapes): see :mod:`umdepth.stages.flow`."""

import argparse

from umdepth.config import load_params
from umdepth.stages.flow import run_prepare_flow

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("flow_set", choices=("kitti", "odometry", "cityscapes"))
    run_prepare_flow(load_params(), p.parse_args().flow_set)

"""DVC stage `prepare_flow@<set>` (kitti, odometry, cityscapes): see :mod:`umdepth.stages.flow`."""

import argparse

from umdepth.stages.entry import run_stage

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("flow_set", choices=("kitti", "odometry", "cityscapes"))
    a = p.parse_args()

    def main() -> None:
        from umdepth.config import load_params
        from umdepth.stages.flow import run_prepare_flow

        run_prepare_flow(load_params(), a.flow_set)

    run_stage(f"prepare_flow@{a.flow_set}", main)

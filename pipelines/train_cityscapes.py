"""DVC stages `train_cityscapes` and `train_cityscapes_baseline@<name>`: see :mod:`umdepth.stages.train`."""

import argparse

from umdepth.stages.entry import run_stage

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--baseline", default=None, help="train baselines.<name> instead of the full model")
    a = p.parse_args()

    def main() -> None:
        from umdepth.config import load_params
        from umdepth.stages.train import run_train_cityscapes

        run_train_cityscapes(load_params(), baseline=a.baseline)

    run_stage("train_cityscapes" if a.baseline is None else f"train_cityscapes_baseline@{a.baseline}", main)

"""DVC stage `train_odometry` (pose net + trajectories of the test sequences): see :mod:`umdepth.stages.train`."""

from umdepth.config import load_params
from umdepth.stages.train import run_train_odometry

if __name__ == "__main__":
    run_train_odometry(load_params())

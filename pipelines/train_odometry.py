"""DVC stage `train_odometry` (pose net + trajectories of the test sequences).

See :mod:`umdepth.stages.train_odometry`.
"""

from umdepth.stages.entry import run_stage

if __name__ == "__main__":

    def main() -> None:
        from umdepth.config import load_params
        from umdepth.stages.train_odometry import run_train_odometry

        run_train_odometry(load_params())

    run_stage("train_odometry", main)

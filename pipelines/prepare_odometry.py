"""DVC stage `prepare_odometry`: see :mod:`umdepth.data.prepare` for what it writes."""

from umdepth.stages.entry import run_stage
from umdepth.tracking import prewarm

if __name__ == "__main__":
    def main() -> None:
        prewarm()  # MLflow is imported in a worker process while this one imports torch (umdepth.tracking.prewarm)
        from umdepth.commands.prepare_cmd import run_prepare

        run_prepare("odometry", progress=False)

    run_stage("prepare_odometry", main)

"""DVC stage `prepare_cityscapes`: see :mod:`umdepth.data.prepare` for what it writes."""

from umdepth.stages.entry import run_stage
from umdepth.tracking import prewarm

if __name__ == "__main__":
    def main() -> None:
        prewarm()  # MLflow is imported in a worker process while this one imports torch (umdepth.tracking.prewarm)
        from umdepth.commands.prepare_cmd import run_prepare

        run_prepare("cityscapes", progress=False)

    run_stage("prepare_cityscapes", main)

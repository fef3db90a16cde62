"""DVC stage `report`: Tables I-IV, figures and README from artifacts/ (see :mod:`umdepth.stages.report`)."""

from umdepth.stages.entry import run_stage
from umdepth.tracking import prewarm

if __name__ == "__main__":
    def main() -> None:
        prewarm()  # MLflow is imported in a worker process while this one imports torch (umdepth.tracking.prewarm)
        from umdepth.config import load_params
        from umdepth.stages.report import run_report

        run_report(load_params())

    run_stage("report", main)

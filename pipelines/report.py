"""DVC stage `report`: Tables I-IV, figures and README from artifacts/ (see :mod:`umdepth.stages.report`)."""

from umdepth.stages.entry import run_stage

if __name__ == "__main__":

    def main() -> None:
        from umdepth.config import load_params
        from umdepth.stages.report import run_report

        run_report(load_params())

    run_stage("report", main)

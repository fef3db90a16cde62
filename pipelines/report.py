"""DVC stage `report`: Tables I-IV, figures and README from artifacts/ (see :mod:`umdepth.stages.report`)."""

from umdepth.config import load_params
from umdepth.stages.report import run_report

if __name__ == "__main__":
    run_report(load_params())

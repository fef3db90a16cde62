"""DVC stage `prepare_cityscapes`: see :mod:`umdepth.data.prepare` for what it writes."""

from umdepth.stages.entry import run_stage

if __name__ == "__main__":

    def main() -> None:
        from umdepth.commands.prepare_cmd import run_prepare

        run_prepare("cityscapes", progress=False)

    run_stage("prepare_cityscapes", main)

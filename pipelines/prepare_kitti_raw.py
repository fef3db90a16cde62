"""DVC stage `prepare_kitti_raw`: see :mod:`umdepth.data.prepare` for what it writes."""

from umdepth.stages.entry import run_stage

if __name__ == "__main__":

    def main() -> None:
        from umdepth.commands.prepare_cmd import run_prepare

        run_prepare("kitti_raw", progress=False)

    run_stage("prepare_kitti_raw", main)

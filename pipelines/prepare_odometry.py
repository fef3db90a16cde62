"""DVC stage `prepare_odometry`: see :mod:`umdepth.data.prepare` for what it writes."""

from umdepth.commands.prepare_cmd import run_prepare

if __name__ == "__main__":
    run_prepare("odometry", progress=False)

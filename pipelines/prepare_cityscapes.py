"""DVC stage `prepare_cityscapes`: see :mod:`umdepth.data.prepare` for what it writes."""

from umdepth.commands.prepare_cmd import run_prepare

if __name__ == "__main__":
    run_prepare("cityscapes", progress=False)

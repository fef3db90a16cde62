"""How a DVC stage entry (``pipelines/*.py``) ends: success, or one line that names what went wrong.

A stage that fails prints ``<stage>: error: <message>`` on stderr and exits 1; the messages of our
errors name the file, key or service at fault. The traceback is for developers: ``UMDEPTH_DEBUG=1``
lets the exception propagate unchanged.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

__all__ = ["run_stage"]


def run_stage(stage: str, main: Callable[[], Any]) -> Any:
    """Call ``main()``; on an exception print one line naming ``stage`` and exit with status 1."""
    try:
        return main()
    except KeyboardInterrupt:
        print(f"{stage}: interrupted", file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    except Exception as exc:  # every failure of a stage ends here
        if os.environ.get("UMDEPTH_DEBUG", "") not in ("", "0"):
            raise
        message = " ".join(str(exc).split()) or type(exc).__name__
        kind = "" if type(exc).__module__.startswith("umdepth") else f"{type(exc).__name__}: "
        print(f"{stage}: error: {kind}{message} (UMDEPTH_DEBUG=1 shows the traceback)", file=sys.stderr, flush=True)
        raise SystemExit(1) from None

"""Run every ``benchmarks/bench_*.py`` module (or those named with ``--only``)."""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import traceback
from pathlib import Path

# before torch is imported (libgomp reads them once): threads sleep when idle (long spinning wrecks timings on
# shared boxes) after a short spin (without it every op waits for threads to wake: docs/decisions.md, "OpenMP")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("GOMP_SPINCOUNT", "10000")

from benchmarks.harness import print_table, run_case, write_json  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="tiny sizes, one repeat: only checks the harness runs")
    parser.add_argument("--only", action="append", default=[], help="module name without bench_ (repeatable)")
    parser.add_argument("--json", default="reports/benchmarks.json", help="where to write the JSON record")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads before running")
    parser.add_argument(
        "--default-malloc",
        action="store_true",
        help="keep glibc's default allocator (default: freed memory kept for reuse, as training and predict run)",
    )
    args = parser.parse_args(argv)
    import torch

    from umdepth.allocator import retain_freed_memory

    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.default_malloc:  # as umdepth's training loop and `umdepth predict` run (train.retain_freed_memory)
        retain_freed_memory()
    pkg_dir = Path(__file__).parent
    names = sorted(m.name[len("bench_") :] for m in pkgutil.iter_modules([str(pkg_dir)]) if m.name.startswith("bench_"))
    if args.only:
        unknown = sorted(set(args.only) - set(names))
        if unknown:
            parser.error(f"unknown benchmark(s) {unknown}; available: {names}")
        names = [n for n in names if n in args.only]
    records: list[dict] = []
    failed: list[str] = []
    for name in names:
        module = importlib.import_module(f"benchmarks.bench_{name}")
        for case in module.cases(quick=args.quick):
            if args.quick:
                case.repeats, case.warmup = 1, 0
            print(f"[bench] {case.name} ...", file=sys.stderr, flush=True)
            try:
                records.append(run_case(case))
            except Exception as exc:  # one failed case (a worker killed for memory, ...) must not lose the others
                traceback.print_exc()
                failed.append(case.name)
                records.append(
                    {
                        "case": case.name,
                        "error": f"{type(exc).__name__}: {exc}",
                        "target": case.target,
                        "info": case.info,
                        "variants": [],
                    }
                )
            write_json(args.json, records)  # after every case: a crash later keeps what was measured
    print_table(records)
    print(f"[bench] wrote {args.json}", file=sys.stderr)
    if failed:
        print(f"[bench] FAILED: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

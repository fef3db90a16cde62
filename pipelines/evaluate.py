"""DVC stages `evaluate@<model>`, `evaluate_student@<seed>`, `evaluate_baseline@...`, `evaluate_ablation@...`:
see :mod:`umdepth.stages.evaluate`."""

import argparse

from umdepth.stages.entry import run_stage

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("model", help="the report's model name (umdepth.stages.runs.model_source)")
    p.add_argument("--seed", type=int, default=None, help="the seed of a compared model")
    a = p.parse_args()

    def main() -> None:
        from umdepth.config import load_params
        from umdepth.stages.evaluate import run_evaluate

        run_evaluate(load_params(), a.model, seed=a.seed)

    run_stage(f"evaluate@{a.model}" + (f" (seed {a.seed})" if a.seed is not None else ""), main)

"""A learner ablation: one reproduction per variant (shared settings + the variant's
overrides), run side by side, then one table across the variants (rlmpc_sumo/ablation.py).

    python scripts/ablation.py --config results/configs/ablation_sm_single.toml \
        --out results/ablations --parallel 2 [--variants base,combined] [--summary-only]

Each variant is a `rlmpc-sumo reproduce` folder, OUT/VARIANT (resumable: finished runs and
evaluations are skipped). OUT/table.md and table.csv: the final and best checkpoints of each
variant on the held-out test episodes (success, collision, timeout with 95% intervals, the
hindsight ceiling, median switches, the last training evaluation's diagnostics), and
OUT/curves.png: the learning curves per variant.
"""

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd

from rlmpc_sumo.ablation import variant_configs, write_summary
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.reproduce import ReproduceConfig, run_all, summarise


def _run(name: str, cfg: ReproduceConfig, out: Path) -> str:
    run_all(cfg, out / name, show_progress=False)
    return name


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--parallel", type=int, default=1, help="variants run side by side")
    ap.add_argument("--variants", default="", help="comma-separated subset, in this order")
    ap.add_argument("--summary-only", action="store_true", help="only re-make the tables")
    args = ap.parse_args()
    try:
        configs = variant_configs(args.config)
        names = [v.strip() for v in args.variants.split(",") if v.strip()] or list(configs)
        missing = sorted(set(names) - set(configs))
        if missing:
            raise RlmpcError(f"unknown variant(s) {missing}; {args.config} has {list(configs)}")
        if not args.summary_only:
            with ProcessPoolExecutor(max(1, args.parallel)) as pool:
                jobs = [pool.submit(_run, n, configs[n], args.out) for n in names]
                for job in jobs:
                    print(f"finished variant {job.result()}", flush=True)
        for name in names:
            if (args.out / name).is_dir():
                summarise(configs[name], args.out / name)
        tab = write_summary({n: configs[n] for n in names}, args.out)
    except RlmpcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    pd.set_option("display.width", 200)
    print((args.out / "table.md").read_text() if len(tab) else "no runs yet")
    (args.out / "command.json").write_text(json.dumps({"argv": sys.argv}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

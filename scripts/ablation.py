"""A learner ablation: one reproduction per variant (shared settings + the variant's
overrides), its runs side by side, then one table across the variants (rlmpc_sumo/ablation.py).
The same as `rlmpc-sumo sweep --config FILE --out OUT --parallel N` (local backend); kept
because the committed ablation's commands name it.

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
from pathlib import Path

import pandas as pd

from rlmpc_sumo.ablation import variant_configs
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.sweep import select_variants, summarise_sweep, sweep


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--parallel", type=int, default=1, help="runs side by side")
    ap.add_argument("--variants", default="", help="comma-separated subset, in this order")
    ap.add_argument("--summary-only", action="store_true", help="only re-make the tables")
    args = ap.parse_args()
    try:
        chosen = select_variants(variant_configs(args.config), args.variants, args.config)
        if args.summary_only:
            tab = summarise_sweep(chosen, args.out)
        else:  # the runs as independent tasks, side by side (rlmpc-sumo sweep, local backend)
            tab = sweep(chosen, args.out, "local", max(1, args.parallel), show_progress=False)
    except RlmpcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    pd.set_option("display.width", 200)
    print((args.out / "table.md").read_text() if len(tab) else "no runs yet")
    (args.out / "command.json").write_text(json.dumps({"argv": sys.argv}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

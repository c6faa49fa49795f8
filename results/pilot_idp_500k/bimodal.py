"""Per finished run: how many of the final evaluation's episodes balanced to the limit (return >= 9000) and the rest.

python results/pilot_idp_500k/bimodal.py results/pilot_idp_500k > results/pilot_idp_500k/bimodal.txt
"""

import json
import sys
from pathlib import Path

import numpy as np

for path in sorted(Path(sys.argv[1]).glob("runs/*/final_eval.json")):
    record = json.loads(path.read_text())
    returns = np.array(record["final_returns"])
    high = returns >= 9000
    low = returns[~high]
    balanced = f"{high.sum()} of {len(returns)} episodes >= 9000" + (
        f" (mean {returns[high].mean():.0f})" if high.any() else ""
    )
    rest = f"; the others {low.min():.0f}..{low.max():.0f}" if len(low) else ""
    print(f"{record['run_id']}: {balanced}{rest}")

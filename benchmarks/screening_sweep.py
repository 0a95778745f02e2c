"""The whole study at the screening fidelity (cupflow.result.SCREENING) with 2 workers, timed.

    PYTHONPATH=. python benchmarks/screening_sweep.py   # writes /tmp/s2/screen_clean.h5

Stage 1 of `cupflow sweep --refine-top` without stage 2.  Figures go to docs/performance.md.
"""

import os
import time

from cupflow import load_study
from cupflow.result import SCREENING
from cupflow.sweep import format_duration, make_plan, run_sweep


def main() -> None:
    study = load_study("workflows/paper.toml")
    out = "/tmp/s2/screen_clean.h5"
    plan = make_plan(study, out, fidelity=SCREENING)
    t0 = time.perf_counter()
    s = run_sweep(plan, out, workers=2, progress=False)
    w = time.perf_counter() - t0
    print(
        f"screening {len(plan.designs)} designs, {s.done} ok, {s.failed} failed in {format_duration(w)} "
        f"with 2 workers; load {os.getloadavg()}",
        flush=True,
    )


if __name__ == "__main__":
    main()

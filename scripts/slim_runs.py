"""Copy a sweep's runs without their checkpoints and wandb files, keeping what
``lemurs compare`` needs: ``summary.json``, ``config.yaml`` and the validation rows of
``metrics.csv``. The result is small enough to commit beside docs/results.md, and
``lemurs compare DEST`` redraws the figures and tables from it.

    python scripts/slim_runs.py sweeps/results_comparison docs/results/comparison
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path


def slim(sweep_dir: Path, destination: Path) -> int:
    copied = 0
    for run_dir in sorted(path.parent for path in (sweep_dir / "runs").glob("*/metrics.csv")):
        target = destination / "runs" / run_dir.name
        target.mkdir(parents=True, exist_ok=True)
        for name in ("summary.json", "config.yaml"):
            if (run_dir / name).is_file():
                shutil.copy2(run_dir / name, target / name)
        with open(run_dir / "metrics.csv", newline="") as source, open(target / "metrics.csv", "w", newline="") as sink:
            reader = csv.DictReader(source)
            writer = csv.DictWriter(sink, fieldnames=reader.fieldnames)
            writer.writeheader()
            for row in reader:
                if row.get("val_loss") or row.get("untrained_val_loss"):
                    writer.writerow(row)
        copied += 1
    return copied


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    print(f"copied {slim(Path(sys.argv[1]), Path(sys.argv[2]))} runs")

"""Write the pretrained examples from sweeps: for every task, the completed run (of all the
sweeps given) whose best checkpoint has the lowest closed-loop validation score
(``best_score`` in its summary; the final distance to the goals after 10 s,
``val_final_distance``) is saved, weights and policy config only, as
``DEST/{task}-{backbone}.ckpt`` with :func:`lemurs.checkpoints.save_policy`.

    python scripts/export_pretrained.py examples/pretrained sweeps/closed_loop_cpu [more sweeps ...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lemurs.checkpoints import load_policy, read_checkpoint, save_policy


def export(sweep_dirs: list[Path], destination: Path) -> list[Path]:
    best: dict[tuple[str, str], tuple[float, Path, dict]] = {}
    summaries = sorted(path for sweep_dir in sweep_dirs for path in (sweep_dir / "runs").glob("*/summary.json"))
    for summary_path in summaries:
        summary = json.loads(summary_path.read_text())
        score = summary.get("best_score")
        if summary.get("status") != "completed" or score is None:
            continue
        key = (summary["task"], summary["backbone"])
        if key not in best or score < best[key][0]:
            best[key] = (score, summary_path.parent, summary)
    written = []
    for (task, backbone), (score, run_dir, summary) in sorted(best.items()):
        checkpoint = run_dir / "checkpoints" / "best.ckpt"
        run_metadata = read_checkpoint(checkpoint).get("lemurs_run", {}) or {}
        path = save_policy(
            load_policy(checkpoint),
            destination / f"{task}-{backbone}.ckpt",
            run=run_dir.name,
            seed=summary.get("seed"),
            best_by=summary.get("best_by"),
            best_score=score,
            best_val_loss=summary.get("best_val_loss"),
            steps=summary.get("steps"),
            data=dict(run_metadata.get("data", {}) or {}),
        )
        written.append(path)
    return written


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    for path in export([Path(arg) for arg in sys.argv[2:]], Path(sys.argv[1])):
        print(f"wrote {path}")

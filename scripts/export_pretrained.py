"""Write the pretrained examples from a sweep: for every task, the completed run whose best
checkpoint has the lowest closed-loop validation score (``best_score`` in its summary; the
final distance to the goals after 10 s, ``val_final_distance``) is saved, weights and policy
config only, as ``DEST/{task}-{backbone}.ckpt`` with :func:`lemurs.checkpoints.save_policy`.

    python scripts/export_pretrained.py sweeps/closed_loop_cpu examples/pretrained
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lemurs.checkpoints import load_policy, read_checkpoint, save_policy


def export(sweep_dir: Path, destination: Path) -> list[Path]:
    best: dict[tuple[str, str], tuple[float, Path, dict]] = {}
    for summary_path in sorted((sweep_dir / "runs").glob("*/summary.json")):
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
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    for path in export(Path(sys.argv[1]), Path(sys.argv[2])):
        print(f"wrote {path}")

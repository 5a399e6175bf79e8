"""Rebuild a policy from a checkpoint alone (backbone, task and head options included).

A checkpoint is a ``torch.save``'d dict with ``hyper_parameters["policy_config"]`` — the
keyword arguments of :func:`lemurs.create_policy` (``PortHamiltonianPolicy.config``) — and
``state_dict`` with the policy's weights under the prefix ``policy.``. Lightning's
checkpoints written by :class:`lemurs.training.LemursModule` have exactly this form, and
:func:`save_policy` writes the same form without Lightning (pretrained examples).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from lemurs.files import atomic_torch_save
from lemurs.head import PortHamiltonianPolicy, create_policy

PREFIX = "policy."
#: A run's imitation policy (``lemurs fit``'s checkpoint chosen by ``best_by``) and, when its
#: recipe ends with the closed-loop tuning stage (``tuning.steps``), the tuned one beside it.
BEST_CHECKPOINT = "best.ckpt"
TUNED_CHECKPOINT = "tuned.ckpt"


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or not a lemurs policy checkpoint."""


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint file with clear errors for a missing, corrupt or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # truncated or not a torch file
        raise CheckpointError(f"checkpoint {str(path)!r} could not be read ({type(error).__name__}: {error})") from error
    if not isinstance(checkpoint, dict) or "policy_config" not in checkpoint.get("hyper_parameters", {}):
        raise CheckpointError(
            f"{str(path)!r} is not a lemurs policy checkpoint (no hyper_parameters['policy_config']); "
            "checkpoints come from 'lemurs fit' or lemurs.checkpoints.save_policy"
        )
    return checkpoint


def run_policy_checkpoint(checkpoint_dir: str | os.PathLike) -> Path:
    """The policy a run produced, in its ``checkpoints/`` folder: ``tuned.ckpt`` where the
    recipe tuned it on the closed loop, else ``best.ckpt`` (which may not exist)."""
    checkpoint_dir = Path(checkpoint_dir)
    tuned = checkpoint_dir / TUNED_CHECKPOINT
    return tuned if tuned.is_file() else checkpoint_dir / BEST_CHECKPOINT


#: Policy options that were removed; a checkpoint that has them off still loads.
REMOVED_OPTIONS = ("token_scale", "force_scale")


def load_policy(path: str | os.PathLike, compile: bool = False) -> PortHamiltonianPolicy:
    """The policy stored in ``path``, in eval mode, on the CPU.

    ``compile``: its rollouts run compiled (``create_policy(..., compile=True)``, checked
    against eager on the first rollout); an execution choice, not stored with the policy.
    """
    checkpoint = read_checkpoint(path)
    config = dict(checkpoint["hyper_parameters"]["policy_config"])
    # checkpoints written before the matched structure existed hold the paper's head
    config.setdefault("structure", "paper")
    for removed in REMOVED_OPTIONS:  # options measured as no help and removed; off (None) loads as before
        if config.pop(removed, None) is not None:
            raise CheckpointError(f"checkpoint {str(path)!r} was trained with {removed}, an option lemurs no longer has")
    policy = create_policy(**config, compile=compile)
    weights = {k[len(PREFIX) :]: v for k, v in checkpoint["state_dict"].items() if k.startswith(PREFIX)}
    missing, unexpected = policy.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not match its policy config: missing {missing}, unexpected {unexpected}"
        )
    return policy.eval()


def checkpoint_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The hyper-parameters stored with a checkpoint (policy config, seeds, data options)."""
    return dict(read_checkpoint(path)["hyper_parameters"])


def save_policy(policy: PortHamiltonianPolicy, path: str | os.PathLike, **metadata: Any) -> Path:
    """Write ``policy`` in the checkpoint form :func:`load_policy` reads (atomically)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "state_dict": {PREFIX + k: v.detach().cpu() for k, v in policy.state_dict().items()},
        "hyper_parameters": {"policy_config": policy.config, **metadata},
    }
    atomic_torch_save(payload, path)
    return path

"""The LightningModule: a port-Hamiltonian policy trained on demonstration windows (method §4).

:class:`LemursModule` holds the policy (``self.policy``), the loss of method §4 (``model.loss``,
:mod:`lemurs.losses`; :func:`~lemurs.losses.window_loss` for validation), Adam, the
closed-loop validation and expert relabelling (:mod:`lemurs.training.closed_loop`), and
raises :class:`~lemurs.training.errors.TrainingDiverged` at the first non-finite loss,
state or gradient.
"""

from __future__ import annotations

import inspect
import math
from typing import Any, Literal, Mapping, Optional

import lightning.pytorch as pl
import torch
from jsonargparse.typing import PositiveFloat, PositiveInt
from torch import Tensor

from lemurs.head import create_policy
from lemurs.compiled import check_training_loss
from lemurs.losses import LOSSES, window_loss
from lemurs.training.closed_loop import ExpertRelabelling, closed_loop_scores
from lemurs.training.errors import TrainingDiverged

__all__ = ["CLOSED_LOOP_SEED", "LemursModule", "module_keys"]

#: Seed of the closed-loop validation starts (``lemurs evaluate`` uses seed 0 by default, so
#: the checkpoint is never chosen on the starts it is reported on).
CLOSED_LOOP_SEED = 7919


class LemursModule(pl.LightningModule):
    """A port-Hamiltonian policy trained on demonstration windows (method §4).

    Args:
        backbone: registered backbone name (``lemurs list``).
        backbone_options: extra keyword arguments of the backbone.
        structure: ``"matched"`` (the executed closed loop is port-Hamiltonian, method §3.1) or
            ``"paper"`` (the paper's head, method §3).
        anchor: matched only: ``"deviation"``, ``"goal_offset"`` or ``"none"`` (how the
            potential is anchored at the goal layout, :class:`~lemurs.head.PortHamiltonianPolicy`).
        pair_force: the pair port's bound [m/s²]: learned neighbour forces that no potential
            makes (``None``: off; method §3.1).
        energy_context: ``"neighbourhood"`` or ``"pairwise"``: what the H backbone sees per slot
            (pairwise keeps H continuous as a time-varying graph's edges change).
        cutoff_plateau: matched only, on distance-based graphs: the fraction of the range over
            which the potential's pair terms keep full weight before fading out (default 0.5).
        damping_floor: matched only, a constant added to every robot's own velocity damping.
        own_gains: matched only, every robot's own learned spring to its goal and damping
            (two scalars shared by all robots, :class:`~lemurs.head.PortHamiltonianPolicy`).
        compile: roll out with the compiled head (:mod:`lemurs.compiled`); the first training
            batch checks the loss and parameter gradients against eager (eager, with a
            warning, where they differ). Off by default: a cold compile costs about a minute.
        j_form: ``"gyrator"`` or ``"general"``; ``None`` takes the backbone's default.
        hops: ``k`` of the k-hop neighbourhoods.
        dynamics: ``"robots"`` (``ṗ = v, v̇ = u``) or ``"desired"`` (``ẋ = (J − R)∇H``).
        solver: torchdiffeq method of the rollout (``"euler"`` in the paper).
        adjoint: gradients by the adjoint method instead of through the solver.
        lr: Adam's learning rate (paper: 1e-3).
        loss: registered loss (:mod:`lemurs.losses`): ``window`` (the paper's) or ``goal_relative``.
        closed_loop_robots: team sizes of the closed-loop validation: at every validation the
            policy runs ``closed_loop_trials`` seeded 10 s rollouts under what the robots
            execute at each size, logged as ``val_final_distance_n{n}`` and, averaged over the
            sizes, ``val_final_distance`` (the best checkpoint's metric with
            ``--best_by closed_loop``), and the test loss per robot against the expert from the
            same starts, ``val_tracking_loss_n{n}`` and ``val_tracking_loss``
            (``--best_by closed_loop_tracking``), and the interaction ratio,
            ``val_interaction_ratio_n{n}`` and ``val_interaction_ratio``. ``None``: the training
            size; ``[]``: off.
        closed_loop_trials: rollouts per size of that validation.
        relabel_every: every this many steps, roll the policy out and label windows from the
            states it visits with the expert (:class:`~lemurs.training.closed_loop.ExpertRelabelling`);
            0 (default) off. Each step then also fits ``relabel_batch`` of those windows per size.
        relabel_robots: team sizes to relabel at (``None``: the training size).
        relabel_batch: relabelled windows per size in every training batch.
        window_curriculum: window lengths (samples) used in turn over equal parts of
            ``max_steps``, each at most ``data.window`` (the data's windows are cut to the
            current length); ``None``: always ``data.window``.
        task, robots, variant, step: the task (linked from ``data.*`` by the CLI).

    The policy is ``self.policy``; ``self.hparams["policy_config"]`` holds the keyword
    arguments of :func:`lemurs.create_policy` that rebuild it, so a checkpoint alone is
    enough for :func:`lemurs.checkpoints.load_policy`.

    Logged: ``train_loss`` every step; ``val_loss`` and ``val_loss_per_robot`` (the loss
    divided by n, method §4's normalisation) averaged over the validation windows; ``test_loss``
    and ``test_loss_per_robot`` likewise. A non-finite loss, rollout state or gradient raises
    :class:`TrainingDiverged` naming the step (on every process at once under DDP).

    Shapes:
        batch: ``{"trajectory": [window, batch, robots, 4], "goal": [batch, robots, 4]}``
    """

    def __init__(
        self,
        backbone: str = "self_attention",
        backbone_options: Optional[dict[str, Any]] = None,
        structure: Literal["matched", "paper"] = "matched",
        anchor: Optional[Literal["deviation", "goal_offset", "none"]] = None,
        pair_force: Optional[PositiveFloat] = None,
        energy_context: Literal["neighbourhood", "pairwise"] = "neighbourhood",
        cutoff_plateau: float = 0.5,
        damping_floor: float = 0.0,
        own_gains: bool = False,
        compile: bool = False,
        j_form: Optional[Literal["gyrator", "general"]] = None,
        hops: PositiveInt = 1,
        dynamics: Literal["robots", "desired"] = "robots",
        solver: Literal["euler", "midpoint", "rk4", "dopri5"] = "euler",
        adjoint: bool = False,
        lr: PositiveFloat = 1e-3,
        loss: str = "window",
        closed_loop_robots: Optional[list[PositiveInt]] = None,
        closed_loop_trials: PositiveInt = 10,
        relabel_every: int = 0,
        relabel_robots: Optional[list[PositiveInt]] = None,
        relabel_batch: PositiveInt = 50,
        window_curriculum: Optional[list[PositiveInt]] = None,
        task: str = "fixed_swapping",
        robots: PositiveInt = 4,
        variant: Optional[str] = None,
        step: Optional[PositiveFloat] = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        task_options = {} if step is None else {"step": float(step)}
        self.policy = create_policy(
            backbone,
            task,
            robots=int(robots),
            variant=variant,
            task_options=task_options,
            backbone_options=dict(backbone_options or {}),
            structure=structure,
            anchor=anchor,
            pair_force=pair_force,
            energy_context=energy_context,
            cutoff_plateau=cutoff_plateau,
            damping_floor=damping_floor,
            own_gains=own_gains,
            compile=compile,
            j_form=j_form,
            hops=int(hops),
            dynamics=dynamics,
            solver=solver,
            adjoint=adjoint,
        )
        self.hparams["policy_config"] = self.policy.config
        self.lr = float(lr)
        self.loss_name = LOSSES.resolve(loss)
        self.loss_function = LOSSES.get(self.loss_name)
        self.closed_loop_robots = [int(robots)] if closed_loop_robots is None else [int(n) for n in closed_loop_robots]
        self.closed_loop_trials = int(closed_loop_trials)
        if relabel_every < 0:
            raise ValueError(f"relabel_every must be ≥ 0 (0: off), got {relabel_every}")
        self.relabel_every = int(relabel_every)
        self.relabel_batch = int(relabel_batch)
        self.relabelling: ExpertRelabelling | None = None
        self.best_val_loss: float | None = None  # the lowest val_loss seen in fit (summary.json)
        self._relabel_robots = [int(robots)] if relabel_robots is None else [int(n) for n in relabel_robots]
        self.window_curriculum = [int(w) for w in window_curriculum] if window_curriculum else None
        if self.window_curriculum is not None and min(self.window_curriculum) < 2:
            raise ValueError(f"window_curriculum lengths must be ≥ 2 samples, got {self.window_curriculum}")
        for size in set(self.closed_loop_robots) | set(self._relabel_robots):
            if not self.policy.any_team_size and size != int(robots):
                raise ValueError(
                    f"backbone {self.policy.backbone_name!r} runs at its training team size {robots} only; "
                    f"closed_loop_robots / relabel_robots cannot include {size}"
                )

    # -- the loss ----------------------------------------------------------------------
    def current_window(self) -> int | None:
        """The window length of the curriculum at this step (``None``: the data's)."""
        if self.window_curriculum is None or self._trainer is None:
            return None
        max_steps = max(int(self.trainer.max_steps or 0), 1)
        stage = min(len(self.window_curriculum) - 1, self.global_step * len(self.window_curriculum) // max_steps)
        return self.window_curriculum[stage]

    def compute_loss(self, batch: Mapping[str, Tensor], training: bool = False) -> tuple[Tensor, Tensor]:
        """The loss of a batch dict: ``model.loss`` in training, :func:`window_loss` otherwise
        (so ``val_loss`` compares runs whatever loss they trained with).

        In training, batches of other team sizes (``batch["extra"]``, ``data.mixed_robots``)
        and relabelled windows add their losses weighted by ``n / n_b`` (per robot, scaled to
        the training size), averaged over the parts; the curriculum cuts the windows.

        Shapes:
            returns the loss ``[]`` and the rollout ``[window, batch, robots, 4]`` (training size)
        """
        if not training:
            return window_loss(self.policy, batch["trajectory"], batch["goal"])
        window = self.current_window()
        loss, prediction = self.loss_function(self.policy, batch["trajectory"][:window], batch["goal"])
        robots = int(batch["goal"].shape[1])
        parts = [loss]
        extra = list(batch.get("extra") or [])
        if self.relabelling is not None:
            extra += [b for n in self.relabelling.robots if (b := self.relabelling.batch(n, self.relabel_batch)) is not None]
        for other in extra:
            other_loss, other_prediction = self.loss_function(self.policy, other["trajectory"][:window], other["goal"])
            self._check_finite(other_loss, other_prediction, "training")
            parts.append(other_loss * robots / int(other["goal"].shape[1]))
        return torch.stack(parts).mean(), prediction

    @staticmethod
    def batch_size_of(batch: Mapping[str, Tensor]) -> int:
        return int(batch["goal"].shape[0])

    def _all_ranks(self, flag: bool) -> bool:
        """True only if ``flag`` holds on every process (so all ranks stop together)."""
        trainer = self._trainer
        if trainer is None or trainer.world_size <= 1:
            return flag
        return bool(trainer.strategy.reduce_boolean_decision(flag, all=True))

    def _check_finite(self, loss: Tensor, prediction: Tensor, stage: str) -> None:
        loss_finite = bool(torch.isfinite(loss).item())
        state_finite = bool(torch.isfinite(prediction).all().item())
        if self._all_ranks(loss_finite and state_finite):
            return
        if not state_finite:
            what = f"non-finite state in the {stage} rollout"
        elif not loss_finite:
            what = f"non-finite {stage} loss ({loss.item()})"
        else:
            what = f"non-finite {stage} loss or state on another process"
        raise TrainingDiverged(self.global_step, what)

    # -- Lightning hooks ---------------------------------------------------------------
    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if self.relabel_every and self.global_step % self.relabel_every == 0 and self.global_step > 0:
            if self.relabelling is None:
                window = int(batch["trajectory"].shape[0])
                self.relabelling = ExpertRelabelling(
                    self._relabel_robots, trials=20, windows=self.relabel_batch * 2, window=window,
                    capacity=self.relabel_batch * 10, seed=int(torch.initial_seed()) % (2**31),
                )
            self.relabelling.refresh(self.policy)

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        if self.policy.compile_enabled:  # once: the compiled loss and gradients against eager
            check_training_loss(self.policy, lambda: self.loss_function(self.policy, batch["trajectory"], batch["goal"])[0])
        loss, prediction = self.compute_loss(batch, training=True)
        self._check_finite(loss, prediction, "training")
        self.log("train_loss", loss, on_step=True, on_epoch=False, prog_bar=True, batch_size=self.batch_size_of(batch))
        return loss

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        finite = all(
            bool(torch.isfinite(parameter.grad).all()) for parameter in self.parameters() if parameter.grad is not None
        )
        if not self._all_ranks(finite):
            raise TrainingDiverged(self.global_step, "non-finite gradient")

    def _evaluation_step(self, batch: Mapping[str, Tensor], prefix: str) -> Tensor:
        loss, prediction = self.compute_loss(batch)
        if self.trainer.state.fn == "fit":
            self._check_finite(loss, prediction, "validation")
        size = self.batch_size_of(batch)
        robots = int(batch["goal"].shape[1])
        self.log(f"{prefix}_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=size, sync_dist=True)
        self.log(f"{prefix}_loss_per_robot", loss / robots, on_step=False, on_epoch=True, batch_size=size, sync_dist=True)
        return loss

    def validation_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        return self._evaluation_step(batch, "val")

    def on_validation_epoch_end(self) -> None:
        """The closed-loop validation (``closed_loop_robots``): final distance after 10 s."""
        loss = self.trainer.callback_metrics.get("val_loss")
        if self.trainer.state.fn == "fit" and loss is not None and math.isfinite(float(loss)):
            self.best_val_loss = min(self.best_val_loss, float(loss)) if self.best_val_loss is not None else float(loss)
        if not self.closed_loop_robots:
            return
        distances, losses, ratios = [], [], []
        for robots in self.closed_loop_robots:
            distance, loss, ratio = closed_loop_scores(self.policy, robots, self.closed_loop_trials, seed=CLOSED_LOOP_SEED)
            self.log(f"val_interaction_ratio_n{robots}", ratio.mean(), on_step=False, on_epoch=True, sync_dist=True)
            self.log(f"val_final_distance_n{robots}", distance.mean(), on_step=False, on_epoch=True, sync_dist=True)
            self.log(f"val_tracking_loss_n{robots}", loss.mean(), on_step=False, on_epoch=True, sync_dist=True)
            distances.append(distance.mean())
            losses.append(loss.mean())
            ratios.append(ratio.mean())
        self.log("val_interaction_ratio", torch.stack(ratios).mean(), on_step=False, on_epoch=True, prog_bar=True, sync_dist=True)
        self.log("val_final_distance", torch.stack(distances).mean(), on_step=False, on_epoch=True, prog_bar=True, sync_dist=True)
        self.log("val_tracking_loss", torch.stack(losses).mean(), on_step=False, on_epoch=True, prog_bar=True, sync_dist=True)

    def test_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        return self._evaluation_step(batch, "test")

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["lemurs_best_val_loss"] = self.best_val_loss

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.best_val_loss = checkpoint.get("lemurs_best_val_loss", self.best_val_loss)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.policy.parameters(), lr=self.lr)

    @torch.no_grad()
    def evaluate_loader(self, batches: Any, limit: int | None = None) -> float | None:
        """Mean :func:`window_loss` over the windows of ``batches`` (first ``limit`` batches).

        Weighted by batch size, i.e. the mean over windows, as the logged ``val_loss``.
        """
        total, count = 0.0, 0
        for index, batch in enumerate(batches):
            if limit is not None and index >= limit:
                break
            if self._trainer is not None:
                batch = self.trainer.strategy.batch_to_device(batch)
            loss, _ = self.compute_loss(batch)
            size = self.batch_size_of(batch)
            total += float(loss) * size
            count += size
        return total / count if count else None


def module_keys() -> set[str]:
    return set(inspect.signature(LemursModule.__init__).parameters) - {"self"}


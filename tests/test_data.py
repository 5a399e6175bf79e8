"""Datasets, the cache, ``lemurs generate``, windows and the DataModule (method §2, §4)."""

from __future__ import annotations

import hashlib
import json

import pytest
import torch

import lemurs.data as data
from lemurs.data import (
    DatasetCacheError,
    generate_dataset,
    generate_main,
    simulate_split,
    window_starts,
)
from lemurs.registry import UnknownNameError
from lemurs.tasks import create_task, list_tasks

VALID_TASKS = "valid tasks: " + ", ".join(list_tasks())  # from the registry: a new task is listed too

SMALL = {"robots": 4, "trajectories": 6, "samples": 40}


@pytest.fixture
def small_dataset(tmp_path):
    return generate_dataset("fixed_swapping", **SMALL, cache_dir=tmp_path, progress=False)


# ---------------------------------------------------------------------------------------
# Generation
# ---------------------------------------------------------------------------------------


def test_shapes_layout_and_splits(small_dataset):
    dataset = small_dataset
    assert dataset.train.shape == dataset.evaluation.shape == (6, 40, 4, 4)
    assert dataset.train_goal.shape == dataset.evaluation_goal.shape == (6, 4, 4)
    assert dataset.train.dtype == torch.float32
    # trajectory first, then time: sample 0 is the start (velocities 0), one Euler step apart
    assert torch.all(dataset.train[:, 0, :, 2:] == 0)
    step = dataset.train[:, 1, :, :2] - dataset.train[:, 0, :, :2]
    assert torch.allclose(step, 0.04 * dataset.train[:, 0, :, 2:])  # p1 = p0 + T v0 = p0
    velocity_step = dataset.train[:, 2, :, :2] - dataset.train[:, 1, :, :2]
    assert torch.allclose(velocity_step, 0.04 * dataset.train[:, 1, :, 2:], atol=1e-6)
    # the two splits come from different seeds
    assert not torch.equal(dataset.train[:, 0], dataset.evaluation[:, 0])
    assert dataset.task.config == create_task("fixed_swapping", robots=4, samples=40).config


def test_flocking_evaluation_split_uses_evaluation_starts(tmp_path):
    dataset = generate_dataset("flocking", robots=4, trajectories=50, samples=5, cache_dir=tmp_path, progress=False)
    assert dataset.train[:, 0, :, :2].min() >= 0  # U[0, 4)²
    assert dataset.evaluation[:, 0, :, :2].min() < 0  # N(0, 0.5²)
    assert abs(dataset.evaluation[:, 0, :, :2].std().item() - 0.5) < 0.1


def test_determinism(tmp_path):
    first = generate_dataset("time_varying_swapping", **SMALL, seed=3, cache_dir=tmp_path / "a", progress=False)
    again = generate_dataset("time_varying_swapping", **SMALL, seed=3, cache_dir=tmp_path / "b", progress=False)
    other = generate_dataset("time_varying_swapping", **SMALL, seed=4, cache_dir=tmp_path / "a", progress=False)
    for name in ("train", "train_goal", "evaluation", "evaluation_goal"):
        assert torch.equal(getattr(first, name), getattr(again, name))
        assert not torch.equal(getattr(first, name), getattr(other, name))
    assert first.metadata["sha256"] == again.metadata["sha256"]


def test_nan_trajectories_are_redrawn():
    task = create_task("fixed_swapping", robots=4, samples=30)
    original = task.sample_initial
    calls = []

    def coincident_first(batch, generator=None):
        state, goal = original(batch, generator)
        if not calls:
            state[1, 1, :2] = state[1, 0, :2]  # two ring neighbours exactly on top of each other
        calls.append((state.clone(), goal.clone()))
        return state, goal

    task.sample_initial = coincident_first
    trajectory, goal, redrawn = simulate_split(task, 5, torch.Generator().manual_seed(0))
    assert redrawn == 1 and [len(state) for state, _ in calls] == [5, 1]
    assert trajectory.shape == (5, 30, 4, 4) and torch.isfinite(trajectory).all()
    (first_state, first_goal), (new_state, new_goal) = calls
    # team 1 was replaced by the redrawn start, with its own goal; the others were kept
    assert torch.equal(trajectory[1, 0], new_state[0]) and torch.equal(goal[1], new_goal[0])
    keep = [0, 2, 3, 4]
    assert torch.equal(trajectory[keep, 0], first_state[keep]) and torch.equal(goal[keep], first_goal[keep])


# ---------------------------------------------------------------------------------------
# Cache
# ---------------------------------------------------------------------------------------


def test_metadata(small_dataset):
    dataset = small_dataset
    metadata = json.loads((dataset.path / data.METADATA_FILE).read_text())
    assert metadata == dataset.metadata
    assert metadata["config"] == {
        "task": "fixed_swapping",
        "robots": 4,
        "variant": "release",
        "step": 0.04,
        "samples": 40,
        "trajectories": 6,
        "seed": 0,
        "format_version": data.FORMAT_VERSION,
    }
    assert metadata["seed"] == 0 and metadata["package_version"]
    assert metadata["created"].endswith("+00:00")
    assert metadata["shapes"]["train"] == [6, 40, 4, 4] and metadata["shapes"]["evaluation_goal"] == [6, 4, 4]
    file_hash = hashlib.sha256((dataset.path / data.DATA_FILE).read_bytes()).hexdigest()
    assert metadata["sha256"] == file_hash
    assert metadata["seeds"]["train"] != metadata["seeds"]["evaluation"]
    for split in ("train", "evaluation"):
        metrics = metadata["metrics"][split]
        assert set(metrics) >= {"final_distance_mean", "final_distance_max", "min_inter_robot_distance"}
        goal = getattr(dataset, f"{split}_goal")
        final = (getattr(dataset, split)[:, -1, :, :2] - goal[..., :2]).norm(dim=-1)
        assert metrics["final_distance_mean"] == pytest.approx(final.mean().item(), rel=1e-5)
        assert metrics["final_distance_max"] == pytest.approx(final.max().item(), rel=1e-5)
        assert 0 < metrics["min_inter_robot_distance"] < 6.0


def test_cache_hit_does_not_regenerate(tmp_path, small_dataset, monkeypatch):
    def must_not_run(*args, **kwargs):
        raise AssertionError("regenerated a cached dataset")

    monkeypatch.setattr(data.dataset, "generate_demonstrations", must_not_run)
    again = generate_dataset("fixed_swapping", **SMALL, cache_dir=tmp_path, progress=False)
    assert again.path == small_dataset.path
    assert again.metadata["created"] == small_dataset.metadata["created"]
    assert torch.equal(again.train, small_dataset.train)
    # also through the name's other spellings
    generate_dataset("Fixed-Swapping", **SMALL, cache_dir=tmp_path, progress=False)


def test_changed_config_is_a_new_entry(tmp_path, small_dataset):
    entries = {small_dataset.path}
    for change in ({"seed": 1}, {"trajectories": 7}, {"samples": 41}, {"variant": "paper"}, {"step": 0.02}, {"robots": 6}):
        dataset = generate_dataset("fixed_swapping", **{**SMALL, **change}, cache_dir=tmp_path, progress=False)
        entries.add(dataset.path)
    other_task = generate_dataset("time_varying_swapping", **SMALL, cache_dir=tmp_path, progress=False)
    entries.add(other_task.path)
    assert len(entries) == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in entries)  # no temporary leftovers


def test_corrupt_entry_is_reported_not_used_and_regenerated_on_request(tmp_path, small_dataset, capsys):
    data_file = small_dataset.path / data.DATA_FILE
    content = data_file.read_bytes()
    data_file.write_bytes(content[: len(content) // 2])
    with pytest.raises(DatasetCacheError) as error:
        generate_dataset("fixed_swapping", **SMALL, cache_dir=tmp_path, progress=False)
    message = str(error.value)
    assert str(data_file) in message and "--regenerate" in message and "sha256" in message
    assert data_file.read_bytes() == content[: len(content) // 2]  # not overwritten
    # the CLI reports it in one line with exit code 1, and regenerates on request
    arguments = ["--task", "fixed_swapping", "--robots", "4", "--trajectories", "6", "--samples", "40", "--out", str(tmp_path), "--quiet"]
    assert generate_main(arguments) == 1
    captured = capsys.readouterr()
    assert "--regenerate" in captured.err and "Traceback" not in captured.err
    assert generate_main(arguments + ["--regenerate"]) == 0
    restored = generate_dataset("fixed_swapping", **SMALL, cache_dir=tmp_path, progress=False)
    assert torch.equal(restored.train, small_dataset.train)
    assert data_file.read_bytes() == content


def test_missing_metadata_is_corrupt_and_regenerate_true_repairs(tmp_path, small_dataset):
    (small_dataset.path / data.METADATA_FILE).unlink()
    with pytest.raises(DatasetCacheError, match="metadata"):
        generate_dataset("fixed_swapping", **SMALL, cache_dir=tmp_path, progress=False)
    repaired = generate_dataset("fixed_swapping", **SMALL, cache_dir=tmp_path, progress=False, regenerate=True)
    assert torch.equal(repaired.train, small_dataset.train)


def test_default_cache_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("LEMURS_DATA_DIR", str(tmp_path / "env-cache"))
    assert data.default_cache_dir() == tmp_path / "env-cache"
    dataset = generate_dataset("flocking", robots=2, trajectories=2, samples=5, progress=False)
    assert dataset.path.parent == tmp_path / "env-cache"
    monkeypatch.delenv("LEMURS_DATA_DIR")
    assert str(data.default_cache_dir()).endswith(".cache/lemurs/datasets")


@pytest.mark.parametrize(
    "options, error, message",
    [
        ({"task": "nope"}, UnknownNameError, VALID_TASKS),
        ({"variant": "fancy"}, ValueError, "valid variants: release, paper"),
        ({"robots": 3}, ValueError, "even"),
        ({"robots": 1}, ValueError, "at least 2"),
        ({"step": 0.0}, ValueError, "step"),
        ({"trajectories": 0}, ValueError, "trajectories"),
    ],
)
def test_generate_dataset_bad_input(tmp_path, options, error, message):
    arguments = {"task": "fixed_swapping", **SMALL, "cache_dir": tmp_path, "progress": False, **options}
    with pytest.raises(error, match=message):
        generate_dataset(**arguments)
    assert not any(tmp_path.iterdir())


# ---------------------------------------------------------------------------------------
# `lemurs generate`
# ---------------------------------------------------------------------------------------


def test_generate_cli_and_plot(tmp_path, capsys):
    plot = tmp_path / "plot.png"
    arguments = ["--task", "flocking", "--robots", "5", "--trajectories", "3", "--samples", "20", "--seed", "2"]
    code = generate_main(arguments + ["--out", str(tmp_path / "cache"), "--plot", str(plot), "--quiet"])
    assert code == 0
    output = capsys.readouterr().out
    dataset = generate_dataset("flocking", robots=5, trajectories=3, samples=20, seed=2, cache_dir=tmp_path / "cache", progress=False)
    assert f"dataset: {dataset.path}" in output
    assert "final distance to goal" in output and "min inter-robot distance" in output
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--task", "nope"], f"unknown task 'nope'; {VALID_TASKS}"),
        (["--task", "flocking", "--variant", "x"], "valid variants: release, paper"),
        (["--task", "fixed_swapping", "--robots", "5"], "even"),
        (["--task", "time_varying_swapping", "--robots", "1"], "at least 2"),
        (["--task", "fixed_swapping", "--step", "-1"], "step"),
        (["--task", "fixed_swapping", "--robots", "four"], "invalid int value"),
    ],
)
def test_generate_cli_errors(tmp_path, capsys, arguments, message):
    assert generate_main(arguments + ["--out", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert message in error and "Traceback" not in error
    assert not any(tmp_path.iterdir())


def test_generate_cli_through_lemurs_dispatcher(tmp_path, capsys):
    from lemurs.cli import main

    assert main(["generate", "--task", "nope", "--out", str(tmp_path)]) == 2


# ---------------------------------------------------------------------------------------
# Windows and the DataModule
# ---------------------------------------------------------------------------------------


def test_window_starts():
    assert window_starts(50, 5, 5).tolist() == list(range(0, 46, 5))  # 10 non-overlapping windows
    assert window_starts(50, 5, 4).tolist() == list(range(0, 46, 4))  # overlap by one: transitions included
    assert window_starts(5, 5, 5).tolist() == [0]
    with pytest.raises(ValueError, match="longer"):
        window_starts(4, 5, 5)


def locate(window, trajectories):
    """(trajectory, start) of a ``[w, n, 4]`` window in ``[L, K, n, 4]`` trajectories."""
    length = window.shape[0]
    for index in range(trajectories.shape[0]):
        for start in range(trajectories.shape[1] - length + 1):
            if torch.equal(trajectories[index, start : start + length], window):
                return index, start
    raise AssertionError("window not found")


def make_datamodule(tmp_path, **options):
    from lemurs.training import DemonstrationDataModule

    settings = dict(
        task="fixed_swapping", robots=4, trajectories=6, samples=40, batch_size=8, resample_every=3,
        eval_windows=12, cache_dir=str(tmp_path),
    )
    settings.update(options)
    return DemonstrationDataModule(**settings)


def take(loader, count):
    iterator = iter(loader)
    return [next(iterator) for _ in range(count)]


def test_datamodule_training_batches(tmp_path):
    from lightning.pytorch import seed_everything

    seed_everything(7, verbose=False)
    module = make_datamodule(tmp_path)
    assert module.task.num_robots == 4 and module.task.name == "fixed_swapping"  # before setup
    module.prepare_data()
    module.setup("fit")
    batches = take(module.train_dataloader(), 7)
    for batch in batches:
        assert set(batch) == {"trajectory", "goal"}
        assert batch["trajectory"].shape == (5, 8, 4, 4) and batch["goal"].shape == (8, 4, 4)
    # the same batch for resample_every = 3 steps, then a new one
    same = [torch.equal(a["trajectory"], b["trajectory"]) for a, b in zip(batches, batches[1:])]
    assert same == [True, True, False, True, True, False]
    # windows are non-overlapping cuts of the training split, with their trajectory's goal
    train = module.dataset.train
    for column in range(8):
        index, start = locate(batches[0]["trajectory"][:, column], train)
        assert start % 5 == 0
        assert torch.equal(batches[0]["goal"][column], module.dataset.train_goal[index])
    # one batch draws distinct windows
    keys = {locate(batches[3]["trajectory"][:, c], train) for c in range(8)}
    assert len(keys) == 8


def test_training_seed_controls_the_batches(tmp_path):
    from lightning.pytorch import seed_everything

    def first_batches(seed):
        seed_everything(seed, verbose=False)
        module = make_datamodule(tmp_path)
        module.setup("fit")
        return [b["trajectory"] for b in take(module.train_dataloader(), 4)]

    a, b, c = first_batches(1), first_batches(1), first_batches(2)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(a[0], c[0])


def test_window_stride_includes_transitions(tmp_path):
    module = make_datamodule(tmp_path, window_stride=4, batch_size=60, resample_every=1)
    module.setup("fit")
    stream = module.train_windows(seed=0)
    starts = set()
    for batch in take(torch.utils.data.DataLoader(stream, batch_size=None), 3):
        for column in range(batch["trajectory"].shape[1]):
            starts.add(locate(batch["trajectory"][:, column], module.dataset.train)[1])
    assert starts <= set(range(0, 36, 4)) and len(starts & {4, 8, 12}) > 0
    assert stream.num_windows == 6 * 9
    with pytest.raises(ValueError, match="window"):
        make_datamodule(tmp_path, window=41)
    with pytest.raises(ValueError, match="window_stride"):
        make_datamodule(tmp_path, window_stride=0)


def test_validation_windows_are_fixed(tmp_path):
    from lightning.pytorch import seed_everything

    def validation(seed, **options):
        seed_everything(seed, verbose=False)
        module = make_datamodule(tmp_path, **options)
        module.setup("validate")
        return module, list(module.val_dataloader())

    module, first = validation(1)
    _, second = validation(99)
    assert [b["trajectory"].shape[1] for b in first] == [8, 4]  # 12 windows in batches of 8
    assert all(torch.equal(x["trajectory"], y["trajectory"]) for x, y in zip(first, second))
    assert all(torch.equal(x["goal"], y["goal"]) for x, y in zip(first, second))
    for batch in first:  # from the evaluation split, with its goals
        for column in range(batch["trajectory"].shape[1]):
            index, start = locate(batch["trajectory"][:, column], module.dataset.evaluation)
            assert start % 5 == 0
            assert torch.equal(batch["goal"][column], module.dataset.evaluation_goal[index])
    test_batches = list(module.test_dataloader())
    assert all(torch.equal(x["trajectory"], y["trajectory"]) for x, y in zip(first, test_batches))
    _, other = validation(1, eval_seed=5)
    assert not torch.equal(first[0]["trajectory"], other[0]["trajectory"])


def test_datamodule_rejects_bad_task(tmp_path):
    with pytest.raises(UnknownNameError, match="valid tasks"):
        make_datamodule(tmp_path, task="nope")
    with pytest.raises(ValueError, match="even"):
        make_datamodule(tmp_path, robots=5)


def test_datamodule_drives_a_lightning_trainer(tmp_path):
    import lightning.pytorch as pl

    class Probe(pl.LightningModule):
        def __init__(self):
            super().__init__()
            self.weight = torch.nn.Parameter(torch.zeros(()))
            self.seen = {"train": [], "val": []}

        def training_step(self, batch, index):
            self.seen["train"].append(batch["trajectory"].shape)
            return (self.weight - batch["trajectory"].mean()) ** 2

        def validation_step(self, batch, index):
            self.seen["val"].append(batch["trajectory"].shape)

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    module = make_datamodule(tmp_path)
    probe = Probe()
    trainer = pl.Trainer(
        max_steps=4, val_check_interval=2, check_val_every_n_epoch=None, logger=False,
        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
        num_sanity_val_steps=0, accelerator="cpu", devices=1,
    )
    trainer.fit(probe, datamodule=module)
    assert probe.seen["train"] == [torch.Size([5, 8, 4, 4])] * 4
    assert probe.seen["val"] == [torch.Size([5, 8, 4, 4]), torch.Size([5, 4, 4, 4])] * 2


def test_plots(tmp_path):
    import matplotlib.pyplot as plt

    from lemurs.plotting import plot_side_by_side, plot_trajectories

    task = create_task("fixed_swapping", robots=4)
    state, goal = task.sample_initial(2, torch.Generator().manual_seed(0))
    trajectory = task.simulate_expert(state, goal, 30)  # [31, 2, 4, 4]: the first team is drawn
    figure = plot_trajectories(trajectory, goal, tmp_path / "one.png", title="t")
    axis = figure.axes[0]
    # one path per robot plus a start and a goal marker each (and 3 legend proxies)
    assert len(axis.lines) == 4 * 3 + 3
    first_path = axis.lines[0].get_xydata()
    assert torch.allclose(torch.tensor(first_path, dtype=torch.float32), trajectory[:, 0, 0, :2])
    figure, axes = plt.subplots()
    assert plot_trajectories(trajectory[:, 1], goal[1], ax=axes) is figure
    plt.close(figure)
    plot_side_by_side(trajectory, trajectory[:10], goal, tmp_path / "two.png")
    for name in ("one.png", "two.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="robots"):
        plot_trajectories(trajectory, goal[:, :3], tmp_path / "bad.png")

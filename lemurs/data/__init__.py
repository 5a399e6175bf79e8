"""The data room: demonstration datasets, their cache, ``lemurs generate`` and training windows.

Lightning-free, so that ``lemurs generate``, ``lemurs cache`` and the tasks do not pay
Lightning's import time; the Lightning DataModule over these windows is
:class:`lemurs.training.DemonstrationDataModule`.

* :mod:`lemurs.data.dataset` — generation (method §2) and the on-disk cache (config hash,
  checksum, atomic entries).
* :mod:`lemurs.data.generate` — ``lemurs generate``; :mod:`lemurs.data.cache` —
  ``lemurs cache list | clear``.
* :mod:`lemurs.data.windows` — windows cut from the trajectories (method §4) and the
  paper's resampled training stream.
"""

from __future__ import annotations

from lemurs.data.dataset import (
    DATA_FILE,
    FORMAT_VERSION,
    METADATA_FILE,
    SPLITS,
    DatasetCacheError,
    DemonstrationDataset,
    config_key,
    dataset_config,
    default_cache_dir,
    entry_directory,
    generate_dataset,
    generate_demonstrations,
    load_dataset,
    simulate_split,
    split_seed,
)
from lemurs.data.generate import generate_main
from lemurs.data.windows import FixedBatches, MixedWindows, ResampledWindows, gather_windows, window_starts

__all__ = [
    "DATA_FILE",
    "FORMAT_VERSION",
    "METADATA_FILE",
    "SPLITS",
    "DatasetCacheError",
    "DemonstrationDataset",
    "FixedBatches",
    "MixedWindows",
    "ResampledWindows",
    "config_key",
    "dataset_config",
    "default_cache_dir",
    "entry_directory",
    "gather_windows",
    "generate_dataset",
    "generate_demonstrations",
    "generate_main",
    "load_dataset",
    "simulate_split",
    "split_seed",
    "window_starts",
]

"""Shared test set-up: one torch thread, and a throwaway dataset cache.

Every test session gets its own ``LEMURS_DATA_DIR`` (under pytest's temporary directory), so
no test writes into a real ``~/.cache/lemurs``; tests that check the cache pass ``tmp_path``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(autouse=True, scope="session")
def _isolated_dataset_cache(tmp_path_factory: pytest.TempPathFactory):
    previous = os.environ.get("LEMURS_DATA_DIR")
    os.environ["LEMURS_DATA_DIR"] = str(tmp_path_factory.mktemp("lemurs-datasets"))
    yield
    if previous is None:
        os.environ.pop("LEMURS_DATA_DIR", None)
    else:
        os.environ["LEMURS_DATA_DIR"] = previous

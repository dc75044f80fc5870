"""Simulator tests run single-threaded: the machine's two cores are shared."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)

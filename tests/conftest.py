import pytest
import torch


@pytest.fixture
def one_thread():
    """Heavy torch tests use one thread: CI and developers run on 2 shared cores."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)

import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

# Under pytest-xdist each worker takes its share of the cores, not all of them.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))


def obstacles_of(td, row: int) -> list[tuple[float, float, float, int]]:
    """The obstacles of one env row as (cx, cy, r, appear_at), padding left out."""
    from uavrl.env import NEVER

    out = []
    for c, r, a in zip(
        td["obstacle_center"][row].tolist(),
        td["obstacle_radius"][row].tolist(),
        td["obstacle_appear_at"][row].tolist(),
        strict=True,
    ):
        if a != NEVER:
            out.append((c[0], c[1], r, a))
    return out


@pytest.fixture
def cuda_device():
    if not torch.cuda.is_available():
        pytest.skip("needs CUDA")
    return torch.device("cuda")

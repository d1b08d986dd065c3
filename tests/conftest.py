import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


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

import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

# Under pytest-xdist each worker takes its share of the cores, not all of them, and so
# do the processes its tests start (``uavrl train`` subprocesses read OMP_NUM_THREADS):
# two workers' subprocesses at every core each oversubscribe the machine.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    _threads = max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))
    torch.set_num_threads(_threads)
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(_threads)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``long`` (tens of seconds: subprocesses, servers) run first, so that
    under ``-n auto --maxschedchunk 1`` short tests fill in at the end and the workers
    finish together, instead of one worker's last long test running alone."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)  # stable: the rest keep their order


def obstacles_of(td, row: int) -> list[tuple[float, float, float, int]]:
    """The obstacles of one env row as (cx, cy, r, appear_at), padding left out."""
    from uavrl.world.env import NEVER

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

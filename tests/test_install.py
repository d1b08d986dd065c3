"""The known-good library set loads, torchrl's compiled extension included."""

import importlib.metadata as md

import torch


def test_torchrl_compiled_extension_loads():
    # With a mismatched torch, torchrl imports fine but its C++ extension
    # fails silently, and the prioritised replay buffer with it.
    import torchrl._torchrl as ext  # noqa: F401
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, PrioritizedReplayBuffer

    rb = PrioritizedReplayBuffer(alpha=0.7, beta=0.5, storage=LazyTensorStorage(64))
    rb.extend(TensorDict(x=torch.arange(32.0), batch_size=[32]))
    sample, info = rb.sample(8, return_info=True)
    assert sample["x"].shape == (8,)
    rb.update_priority(info["index"], torch.full((8,), 5.0))


def test_versions_in_constraints_are_installed():
    from pathlib import Path

    pins = {}
    for line in (Path(__file__).parent.parent / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if "==" in line:
            name, version = line.split("==")
            pins[name.lower()] = version
    for name in ("torch", "torchrl", "tensordict", "gymnasium", "mlflow", "pyyaml"):
        assert md.version(name).split("+")[0] == pins[name].split("+")[0], name

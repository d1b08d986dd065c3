"""Checkpoints, written atomically: a temp file in the same folder, fsync, rename, fsync the folder.

Also what a checkpoint needs beyond ``state_dict()``s: the random generators, and
the filled part of a replay buffer.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import torch
from tensordict import TensorDict
from torchrl.data import ReplayBuffer

__all__ = [
    "atomic_write",
    "save_checkpoint",
    "load_checkpoint",
    "rng_state",
    "set_rng_state",
    "buffer_state",
    "load_buffer_state",
]


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """``write(file)`` into ``path`` so that a crash leaves the old file or the new one, never half.

    A temp file in the same folder, fsync, rename, then an fsync of the folder, so
    the new name survives a power cut too.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` with ``torch.save``, atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda f: torch.save(state, f))


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms that cannot open a folder (Windows)
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    return torch.load(Path(path), map_location=device, weights_only=False)


def rng_state() -> dict[str, Any]:
    state = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


def buffer_state(buffer: ReplayBuffer) -> dict[str, Any]:
    """A TorchRL replay buffer's ``state_dict()`` holding only the filled part of its storage.

    ``LazyTensorStorage`` allocates all of ``max_size`` at the first write, and its
    ``state_dict`` saves all of it: 1e6 transitions of zeros for a buffer that holds
    100k. Here the storage tensor is cut to ``len(buffer)`` rows (with the buffer
    never wrapped these are its transitions in write order; once wrapped, all of
    them in storage order); writer cursor, write count and sampler state are kept.
    """

    state = buffer.state_dict()
    storage = state["_storage"]
    if storage.get("initialized") and storage.get("_storage"):
        data = TensorDict().load_state_dict(storage["_storage"], strict=False)
        storage = {**storage, "max_size": int(data.shape[0]), "_storage": data[: len(buffer)].clone().state_dict()}
        state["_storage"] = storage
    return state


def load_buffer_state(buffer: ReplayBuffer, state: dict[str, Any]) -> None:
    """Restore :func:`buffer_state` into a new buffer of the same kind and size, on the
    device of the buffer's storage (a checkpoint is read onto the CPU)."""

    storage = state["_storage"]
    if "max_size" in storage:
        data = TensorDict().load_state_dict(storage["_storage"], strict=False)
        size = storage["max_size"]
        device = getattr(buffer.storage, "device", None)
        device = None if device in (None, "auto") else device
        full = data.apply(lambda x: x.new_zeros((size, *x.shape[1:]), device=device), batch_size=[size], device=device)
        full[: data.shape[0]] = data.to(device) if device is not None else data
        storage = {k: v for k, v in storage.items() if k != "max_size"}
        storage["_storage"] = full.state_dict()
        state = {**state, "_storage": storage}
    buffer.load_state_dict(state)

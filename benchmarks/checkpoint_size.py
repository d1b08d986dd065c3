"""Size on disk and write/read time of a checkpoint's replay buffer: uavrl's (the filled
part only) beside TorchRL's own ``ReplayBuffer.state_dict()`` (the whole allocated storage).

A buffer of capacity ``--capacity`` holding ``--filled`` transitions of the paper's env
(the keys uavrl stores: 33-number observation and next observation, action, reward,
done, terminated), collected from real env steps with random actions.

    python benchmarks/checkpoint_size.py [--capacity 1000000] [--filled 100000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from uavrl.config.recipes import Recipe, load_recipe
from uavrl.learning.algos.base import TRANSITION_KEYS
from uavrl.learning.train import make_replay_buffer, make_train_env
from uavrl.records.checkpoint import buffer_state, load_buffer_state, save_checkpoint

ROOT = Path(__file__).resolve().parent.parent


def fill(recipe: Recipe, filled: int):
    buffer = make_replay_buffer(recipe)
    env = make_train_env(recipe, recipe.curriculum[-1], seed=0)
    td = env.reset()
    while len(buffer) < filled:
        td["action"] = env.action_spec.rand()
        stepped, td = env.step_and_maybe_reset(td)
        buffer.extend(stepped.select(*TRANSITION_KEYS))
    return buffer


def timed_save(state, path: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    save_checkpoint({"buffer": state}, path)
    return time.perf_counter() - t0, path.stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--capacity", type=int, default=1_000_000)
    ap.add_argument("--filled", type=int, default=100_000)
    ap.add_argument("--num-envs", type=int, default=1000, help="UAVs stepped at once while filling")
    ap.add_argument("--no-write", action="store_true", help="print only; do not write docs/benchmarks.md")
    args = ap.parse_args()
    recipe = load_recipe(ROOT / "recipes" / "sac.yaml", [f"algorithm.buffer_size={args.capacity}",
                                                        f"env.num_envs={args.num_envs}"])
    buffer = fill(recipe, args.filled)
    with tempfile.TemporaryDirectory() as tmp:
        ours_s, ours_b = timed_save(buffer_state(buffer), Path(tmp) / "ours.pt")
        t0 = time.perf_counter()
        restored = make_replay_buffer(recipe)
        load_buffer_state(restored, torch.load(Path(tmp) / "ours.pt", weights_only=False)["buffer"])
        load_s = time.perf_counter() - t0
        assert len(restored) == len(buffer)
        theirs_s, theirs_b = timed_save(buffer.state_dict(), Path(tmp) / "torchrl.pt")
    per = ours_b / len(buffer)
    rows = [
        ("uavrl checkpoint (filled part)", ours_b, ours_s),
        ("TorchRL `ReplayBuffer.state_dict()`", theirs_b, theirs_s),
    ]
    body = [
        "## Checkpoint size: replay buffer",
        "",
        f"A buffer of capacity {args.capacity:,} holding {len(buffer):,} transitions of the paper's env "
        f"({per:.0f} bytes each on disk), saved as a checkpoint holds it (atomic write, fsync).",
        "",
        "| what is saved | size on disk | write time |",
        "|---|---:|---:|",
        *[f"| {name} | {b / 2**20:,.1f} MiB | {s:.2f} s |" for name, b, s in rows],
        "",
        f"Restoring uavrl's into a new buffer: {load_s:.2f} s. Ratio of sizes: {theirs_b / ours_b:.1f}x.",
    ]
    text = "\n".join(body)
    from _report import publish

    publish("checkpoint-size", text, write=not args.no_write)


if __name__ == "__main__":
    main()

"""The start of a training run: the checkpoint a resume goes on from (on this disk or
fetched from the run's MLflow artifacts), and the run's tracker and output folder, new
or the same run again."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from uavrl.config.provenance import INPUT_CLASS_TAG, provenance
from uavrl.config.recipes import Recipe, flatten, recipe_from_mapping, recipe_to_dict
from uavrl.records.checkpoint import load_buffer_state, load_checkpoint
from uavrl.records.run_checkpoints import CHECKPOINT_TAG, fetch_checkpoint, find_checkpoint
from uavrl.records.tracking import git_commit, make_tracker, read_spool
from uavrl.records.urls import masked_values

__all__ = ["SPOOL_NAME", "load_resume", "open_run", "restore_buffer"]

SPOOL_NAME = "tracking-pending.json"


def output_dir(recipe: Recipe, run_id: str | None) -> Path:
    name = run_id or time.strftime("run-%Y%m%d-%H%M%S")
    return Path(recipe.training.output_dir) / name


def load_resume(resume: str | Path, recipe: Recipe | None) -> tuple[Recipe, dict[str, Any], Path]:
    """The checkpoint to resume, its recipe (the run's; one given beside ``--resume`` is
    not used), and where it lies: on this disk, or fetched from the run's artifacts into
    this machine's outputs (a ``checkpoint.pt`` in a folder of its own there)."""
    uri = recipe.tracking.tracking_uri if recipe else None
    try:
        path = find_checkpoint(str(resume), uri)
    except FileNotFoundError:
        if Path(str(resume)).exists():
            raise
        base = Path(recipe.training.output_dir) if recipe else Path("outputs")
        path = fetch_checkpoint(str(resume), uri, base / str(resume))
        print(f"resume: checkpoint fetched from run {resume}'s artifacts into {path.parent}", file=sys.stderr)
        ckpt = load_checkpoint(path, "cpu")
        ckpt["output_dir"] = str(path.parent)  # the run continues in this machine's folder
    else:
        ckpt = load_checkpoint(path, "cpu")
    return recipe_from_mapping(ckpt["recipe"], f"checkpoint {resume}", saved=True), ckpt, path


def open_run(recipe: Recipe, ckpt: dict[str, Any] | None, ckpt_path: Path | None, run_id: str | None,
              parent_run_id: str | None, tags: dict[str, str] | None):
    """The run's tracker and output folder: a new run with its params, tags and recipe;
    or the same run again, with what its last process had not delivered."""
    tracker = make_tracker(
        recipe.tracking.enabled,
        experiment=recipe.tracking.experiment,
        run_name=recipe.tracking.run_name or recipe.name,
        tracking_uri=recipe.tracking.tracking_uri,
        run_id=run_id,
        parent_run_id=parent_run_id,
    )
    out_dir = Path(ckpt["output_dir"]) if ckpt else output_dir(recipe, tracker.run_id)
    tracker.spool_path = out_dir / SPOOL_NAME
    own_ckpt = out_dir / "checkpoint.pt"
    if ckpt_path is not None and ckpt_path.resolve() == own_ckpt.resolve():
        # Wherever it came from, the run's checkpoint tag names the file it now writes.
        tracker.set_tags({CHECKPOINT_TAG: str(own_ckpt.resolve())}, now=True)
    if run_id is not None:
        tracker.skip_logged_points()
        if ckpt is None:
            print(f"run {run_id}: no checkpoint was written; training it again from the start in the same "
                  "run (the points it has keep their values; the same steps are not logged again)", file=sys.stderr)
    if ckpt is None:
        resolved = recipe_to_dict(recipe)
        known = provenance(recipe)
        tracker.log_params(masked_values({**flatten(resolved), "input_class": known["input_class"]}))
        tracker.set_tags(
            {
                INPUT_CLASS_TAG: known["input_class"],
                "uavrl.training_help": json.dumps(known["training_help"]) if known["training_help"] else "none",
                "algorithm": recipe.algorithm.name,
                "scenario": " -> ".join(s.label for s in recipe.curriculum),
                "seed": recipe.training.seed,
                "git_commit": git_commit(),
                "recipe": recipe.name,
                CHECKPOINT_TAG: str(own_ckpt.resolve()),
                **(tags or {}),
            },
            now=True,
        )
        shown = {**resolved, "tracking": masked_values(resolved["tracking"])}  # the URL's password: not in the store
        tracker.log_dict(shown, "recipe.yaml")
    else:
        # A spool written after this very checkpoint holds all its undelivered ops and
        # the later ones; an older one (its run resumed and checkpointed since) does not.
        spool = read_spool(out_dir / SPOOL_NAME)
        fresh = spool is not None and spool.get("after_checkpoint") == ckpt.get("id")
        tracker.replay(spool["ops"] if fresh else ckpt.get("tracking", []))
    return tracker, out_dir


def restore_buffer(buffer, ckpt: dict[str, Any], state, recipe: Recipe, complete: bool) -> None:
    """The replay buffer as ``ckpt`` left it; without it in the checkpoint
    (``training.checkpoint_buffer: false``), no updates until it refills, where the run
    left alone would have had transitions in it (not where the next stage empties it
    anyway). ``state`` is the run's :class:`~uavrl.learning.run_state.TrainState`."""
    if ckpt.get("buffer") is not None:
        load_buffer_state(buffer, ckpt["buffer"])
        return
    stage_done = state.stage_frames >= recipe.curriculum[state.stage].timesteps
    emptied_next = stage_done and state.stage + 1 < len(recipe.curriculum) and not recipe.training.carry_buffer
    if complete or emptied_next:
        return
    starts = recipe.algorithm.learning_starts
    state.warmup_until = max(state.warmup_until, state.total_frames + starts)
    print(f"resume: the replay buffer was not checkpointed (training.checkpoint_buffer: false); "
          f"no updates for the next {starts} timesteps (algorithm.learning_starts) while it refills", file=sys.stderr)

"""A run's files found wherever they are: its checkpoint (a path, a run folder, the run's
MLflow tag ``uavrl.checkpoint`` naming a file on this disk, or the run's artifact
``checkpoint/checkpoint.pt`` fetched through the tracking server, for a resume on a
machine without the disk the run was trained on) and its policy (``model.pt`` on this
disk, else the run's artifact ``model/model.pt``)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from uavrl.records.tracking import check_tracking_server, default_tracking_uri

__all__ = ["CHECKPOINT_ARTIFACT", "CHECKPOINT_TAG", "MODEL_ARTIFACT", "fetch_checkpoint", "find_checkpoint", "find_model",
           "model_source"]

#: The run's tag naming its checkpoint file on the disk that writes it.
CHECKPOINT_TAG = "uavrl.checkpoint"
CHECKPOINT_ARTIFACT = "checkpoint/checkpoint.pt"
#: A finished run's policy (the actor, its network's config and the recipe).
MODEL_ARTIFACT = "model/model.pt"


def fetch_checkpoint(run: str, tracking_uri: str | None, dest: Path) -> Path:
    """Download run ``run``'s checkpoint artifact into the folder ``dest``: a resume on a
    machine without the disk the run was trained on (the artifact store is shared)."""


    created = not dest.exists()
    dest.mkdir(parents=True, exist_ok=True)
    try:
        with tempfile.TemporaryDirectory(dir=dest) as tmp:
            local = Path(MlflowClient(default_tracking_uri(tracking_uri)).download_artifacts(run, CHECKPOINT_ARTIFACT, tmp))
            target = dest / "checkpoint.pt"
            local.replace(target)  # whole or not at all
    except (MlflowException, OSError) as exc:
        if created:
            dest.rmdir()  # no empty run folder left behind
        raise FileNotFoundError(f"--resume {run}: no checkpoint on this disk and no {CHECKPOINT_ARTIFACT} artifact "
                                f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    return target


def find_checkpoint(run: str, tracking_uri: str | None = None) -> Path:
    """A checkpoint path, a run folder, or the MLflow run id whose tag points at one."""
    p = Path(run)
    if p.is_file():
        return p
    if p.is_dir() and (p / "checkpoint.pt").is_file():
        return p / "checkpoint.pt"

    uri = default_tracking_uri(tracking_uri)
    check_tracking_server(uri)
    try:
        path = MlflowClient(uri).get_run(run).data.tags.get(CHECKPOINT_TAG)
    except MlflowException:
        path = None
    if not path or not Path(path).is_file():
        raise FileNotFoundError(f"--resume {run}: no checkpoint found (run tag {CHECKPOINT_TAG}={path!r})")
    return Path(path)


def model_source(output_dir: str | Path, run_id: str) -> Path | str:
    """Where run ``run_id``'s policy is read from: its ``model.pt`` under ``output_dir``
    where this disk has it, else the run id (its ``model/model.pt`` artifact)."""
    local = Path(output_dir) / run_id / "model.pt"
    return local if local.is_file() else run_id


def find_model(source: str | Path, tracking_uri: str | None = None, dest: str | Path | None = None) -> Path:
    """A policy file on this disk: ``source`` itself (a ``model.pt`` or a checkpoint), a run
    folder's ``model.pt`` (else its ``checkpoint.pt``), or an MLflow run id's
    ``model/model.pt`` downloaded (into ``dest``, a folder; MLflow's temporary one without)."""
    p = Path(source)
    if p.is_dir():
        p = p / "model.pt" if (p / "model.pt").is_file() else p / "checkpoint.pt"
    if p.is_file():
        return p
    try:
        client = MlflowClient(default_tracking_uri(tracking_uri))
        return Path(client.download_artifacts(str(source), MODEL_ARTIFACT, None if dest is None else str(dest)))
    except (MlflowException, OSError) as exc:
        raise FileNotFoundError(f"{source}: neither a model/checkpoint file nor an MLflow run with {MODEL_ARTIFACT} "
                                f"({exc})") from None

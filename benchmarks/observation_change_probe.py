"""A probe, not an option: does seeing how the observation changed help a policy damp
its turns? ``recipe_probe.py`` with the observation extended by its change since the
last step, ``(o_t, clip(scale * (o_t - o_{t-1}), -1, 1))`` (68 numbers with the
previous action observed), behind docs/results.md's "Where the rest of the turning is".

It patches ``make_env`` (training, validation and evaluation) and the recipe's
observation size in this process only, so the models it saves load only here. The
last raw observation is carried in the tensordict (key ``obs_last_raw``), as
``PreviousAction`` carries the last action, so TorchRL's ``step_mdp`` and
evaluation's compaction keep it per UAV; TorchRL's ``CatFrames`` keeps its frames in
the transform instead, which a batch compacted mid-evaluation would misalign.

    python benchmarks/observation_change_probe.py TAG RECIPE [overrides ...] [--out probes.jsonl]
    (FRAME_SCALE=10 by default)
"""

from __future__ import annotations

import os

import recipe_probe
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

import uavrl.evaluate
import uavrl.stack
import uavrl.train
from uavrl.recipes import EnvSection

SCALE = float(os.environ.get("FRAME_SCALE", "10"))
RAW = "obs_last_raw"


class ObservationChange(Transform):
    """``"observation"`` with its scaled change since the last step appended."""

    def __init__(self) -> None:
        super().__init__(in_keys=["observation"], out_keys=["observation"])

    @staticmethod
    def _join(raw: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        return torch.cat((raw, (SCALE * (raw - prev)).clamp(-1.0, 1.0)), -1)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        raw = next_tensordict.get("observation")
        prev = tensordict.get(RAW)
        next_tensordict.set(RAW, raw.clone())
        next_tensordict.set("observation", self._join(raw, prev))
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        raw = tensordict_reset.get("observation")
        tensordict_reset.set(RAW, raw.clone())
        tensordict_reset.set("observation", self._join(raw, raw))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec["observation"]
        observation_spec[RAW] = spec.clone()
        low = torch.cat((spec.space.low, -torch.ones_like(spec.space.low)), -1)
        high = torch.cat((spec.space.high, torch.ones_like(spec.space.high)), -1)
        observation_spec["observation"] = Bounded(low, high, (*spec.shape[:-1], 2 * spec.shape[-1]),
                                                  dtype=spec.dtype, device=spec.device)
        return observation_spec


_make_env = uavrl.stack.make_env
_observation_size = EnvSection.observation_size


def make_env(*args, **kwargs):
    env = _make_env(*args, **kwargs)
    env.append_transform(ObservationChange())
    return env


def main() -> None:
    uavrl.stack.make_env = uavrl.train.make_env = uavrl.evaluate.make_env = make_env
    EnvSection.observation_size = property(lambda self: 2 * _observation_size.fget(self))
    recipe_probe.main()


if __name__ == "__main__":
    main()

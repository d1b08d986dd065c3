"""Wall clock to a solved policy, beside Stable-Baselines3.

uavrl trains ``recipes/best-sac.yaml`` (its curriculum, its UAVs per env step, its
update ratio); SB3's SAC trains the same networks on the same curriculum, maps and
reward (through uavrl's gymnasium view: the action-rate penalty and the previous
action observed included), with 1 or 8 envs. Every ``--eval-every`` timesteps both
are paused and evaluated on test I and test II (deterministic, start jitter 5 /
±10°, ``--episodes`` each, uavrl's batched evaluation for both); the clock stops
while they are evaluated. "Solved" is the first evaluation with success ≥
``--target`` on both maps; the time to it is the training wall clock up to it.
Median over seeds; a run that never solves within its budget counts as its whole
budget and is marked.

    pip install -c constraints.txt -e ".[bench]"
    python benchmarks/time_to_solve.py [--seeds 0 1 2] [--sb3-envs 1 8] [--no-write]
    python benchmarks/time_to_solve.py --uavrl "env.num_envs=64 algorithm.updates_per_step=0.0625"
    python benchmarks/time_to_solve.py --sb3-envs --no-plain --no-write --uavrl "env.num_envs=32"  # a lever alone
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from pathlib import Path

import torch
from _report import publish
from tensordict import TensorDictBase
from torch import nn

from uavrl.evaluate import evaluate_policy
from uavrl.recipes import Recipe, load_recipe

ROOT = Path(__file__).resolve().parent.parent
RECIPE = ROOT / "recipes" / "best-sac.yaml"
MAPS = ("test_unfamiliar", "test_sudden_threat")


class _Solved(Exception):
    """Raised from uavrl's progress hook to end a run once it is solved."""


class Clock:
    """Training wall clock with the evaluations taken out, and the first solved point."""

    def __init__(self, recipe: Recipe, target: float, episodes: int, every: int) -> None:
        self.recipe, self.target, self.episodes, self.every = recipe, target, episodes, every
        self.t0 = time.perf_counter()
        self.paused = 0.0
        self.next_eval = every
        self.solved: tuple[float, int] | None = None
        self.last: dict[str, float] = {}

    def check(self, step: int, policy: nn.Module) -> bool:
        """Evaluate at the cadence; True once both maps reach the target."""
        if step < self.next_eval:
            return False
        self.next_eval = step + self.every
        t = time.perf_counter()
        self.last = {m: evaluate_policy(policy, m, self.episodes, "deterministic", 5.0, 10.0, self.recipe.env,
                                        seed=7)["success_rate"] for m in MAPS}
        self.paused += time.perf_counter() - t
        if min(self.last.values()) >= self.target and self.solved is None:
            self.solved = (time.perf_counter() - self.t0 - self.paused, step)
        return self.solved is not None

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0 - self.paused


def run_uavrl(seed: int, args, levers: list[str]) -> tuple[float, int, bool]:
    from uavrl.train import train

    # No policy selection (training.select): it chooses the run's final policy among
    # validations at the end, which a run stopped once solved never reaches; SB3 has none.
    recipe = load_recipe(RECIPE, [f"training.seed={seed}", "tracking.enabled=false", "training.progress=false",
                                  "training.select.every=0",
                                  "evaluation.scenarios=[]", f"training.log_every={args.eval_every // 4}",
                                  "training.output_dir=outputs/bench-time-to-solve", *args.overrides, *levers])
    clock = Clock(recipe, args.target, args.episodes, args.eval_every)

    def progress(step, metrics, algo):  # noqa: ARG001 - the hook's signature
        if clock.check(step, algo.actor):
            raise _Solved

    with contextlib.suppress(_Solved):  # solved: the run ends there
        train(recipe, progress=progress)
    total = sum(s.timesteps for s in recipe.curriculum)
    return (clock.solved[0], clock.solved[1], True) if clock.solved else (clock.elapsed(), total, False)


class SB3Policy(nn.Module):
    """An SB3 policy as a TensorDict policy for uavrl's evaluation (deterministic action)."""

    def __init__(self, model) -> None:
        super().__init__()
        self.model = model

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            action = self.model.policy._predict(td["observation"].to(self.model.device), deterministic=True)
        return td.set("action", action.to(td["observation"].dtype).reshape(*td.batch_size, -1))


def run_sb3(seed: int, n_envs: int, args) -> tuple[float, int, bool]:
    import gymnasium
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import uavrl  # noqa: F401 - registers the gymnasium env

    recipe = load_recipe(RECIPE, args.overrides)
    e, a = recipe.env, recipe.algorithm
    kwargs = {"action_rate_penalty": e.action_rate_penalty, "action_rate_power": e.action_rate_power,
              "probe_spacing": e.probe_spacing,
              "observe_previous_action": e.observe_previous_action,
              "apf": e.apf, "world": e.world, "reward_baseline": e.reward_baseline,
              "attraction": e.attraction, "geodesic_margin": e.geodesic_margin, "shaping": e.shaping,
              "geodesic_solver": e.geodesic_solver, "route_preview": e.route_preview}

    def envs(scenario):
        if n_envs == 1:
            return gymnasium.make("uavrl/RoutePlanning-v0", scenario=scenario, **kwargs)
        return make_vec_env("uavrl/RoutePlanning-v0", n_envs=n_envs, seed=seed, env_kwargs={"scenario": scenario, **kwargs})

    clock = Clock(recipe, args.target, args.episodes, args.eval_every)
    policy = None

    class Check(BaseCallback):
        def __init__(self, offset: int) -> None:
            super().__init__()
            self.offset = offset

        def _on_step(self) -> bool:
            return not clock.check(self.offset + self.num_timesteps, policy)

    stages = [(s.scenario, s.timesteps) for s in recipe.curriculum]
    # One update per a.updates_per_step timesteps, as the recipe (SB3: every env step, n_envs transitions).
    model = SAC("MlpPolicy", envs(stages[0][0]), learning_rate=a.lr, buffer_size=a.buffer_size,
                learning_starts=a.learning_starts, batch_size=a.batch_size, tau=a.tau, gamma=a.gamma,
                train_freq=1, gradient_steps=max(1, round(n_envs * a.updates_per_step)),
                policy_kwargs={"net_arch": list(recipe.network.actor)}, seed=seed, device="cpu", verbose=0)
    policy = SB3Policy(model)
    done = 0
    for k, (scenario, steps) in enumerate(stages):
        if k:
            model.set_env(envs(scenario))
        model.learn(total_timesteps=steps, callback=Check(done), reset_num_timesteps=True)
        done += steps
        if clock.solved:
            break
    return (clock.solved[0], clock.solved[1], True) if clock.solved else (clock.elapsed(), done, False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--sb3-envs", type=int, nargs="*", default=[1, 8], help="none: uavrl alone")
    ap.add_argument("--eval-every", type=int, default=2000)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--target", type=float, default=0.95)
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--uavrl", action="append", default=[], metavar='"KEY=VALUE ..."',
                    help="a row of uavrl with these overrides of best-sac.yaml (its levers: num_envs, the update "
                         "ratio, ...), beside best-sac.yaml as it is; repeatable")
    ap.add_argument("--no-plain", action="store_true", help="leave out the row of best-sac.yaml as it is")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE overrides of best-sac.yaml, for both")
    args = ap.parse_args()
    variants = ([] if args.no_plain else [[]]) + [v.split() for v in args.uavrl]
    labels = ["uavrl best-sac.yaml" + (f" with `{' '.join(v)}`" if v else "") for v in variants]
    rows: dict[str, list[tuple[float, int, bool]]] = {label: [] for label in labels}
    rows.update({f"Stable-Baselines3 SAC, {n} env{'s' if n > 1 else ''}": [] for n in args.sb3_envs})
    for seed in args.seeds:
        for label, levers in zip(labels, variants, strict=True):
            rows[label].append(run_uavrl(seed, args, levers))
        for n in args.sb3_envs:
            rows[f"Stable-Baselines3 SAC, {n} env{'s' if n > 1 else ''}"].append(run_sb3(seed, n, args))
        print({k: v[-1] for k, v in rows.items()}, flush=True)
    med = {k: statistics.median(t for t, _, _ in v) for k, v in rows.items()}
    best_sb3 = min((v for k, v in med.items() if k.startswith("Stable")), default=float("nan"))
    lines = [
        "## Time to a solved policy, beside Stable-Baselines3",
        "",
        f"`recipes/best-sac.yaml` and SB3's SAC with the same networks, curriculum, maps and reward; evaluated every "
        f"{args.eval_every:,} timesteps on both test maps (deterministic, start jitter 5 / ±10°, {args.episodes} "
        f"episodes each), the clock stopped meanwhile. Solved: success ≥ {args.target:.0%} on both maps. Seeds "
        f"{args.seeds}; torch threads {torch.get_num_threads()}. A run marked * never solved within its budget and "
        "counts as its whole training time.",
        "",
        "| run | median seconds to solved | per seed (seconds, timesteps) | vs SB3's best |",
        "|---|---:|---|---:|",
    ]
    for k, v in rows.items():
        per = ", ".join(f"{t:.0f}{'' if ok else '*'} ({n:,})" for t, n, ok in v)
        lines.append(f"| {k} | {med[k]:.0f} | {per} | {med[k] / best_sb3:.2f}x |")
    publish("time-to-solve", "\n".join(lines), not args.no_write)


if __name__ == "__main__":
    main()

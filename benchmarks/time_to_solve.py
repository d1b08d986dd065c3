"""Time to a solved policy, beside Stable-Baselines3, one thing measured at a time.

Both sides learn the same problem: ``recipes/best-sac.yaml``'s networks, learning rate,
batch, buffer, discount, target rate, update ratio, curriculum, maps and reward
(through uavrl's gymnasium view for SB3: the action-rate penalty and the previous
action observed included), with none of uavrl's extras on either side: no teacher
(``algorithm.guidance.weight=0``), no CAPS terms, one-step critic targets, no policy
selection. It runs on two fields: the paper's (``env.attraction=paper``, no route
preview: the ``local`` inputs) and best-sac.yaml's geodesic field with the route
preview (``map-wide``). It reports apart:

1. env steps per second: uavrl's batched env at the recipe's UAVs per step, and SB3's
   view of the same env with 1 and 8 envs (random actions, UAV-steps per second);
2. timesteps to a solved policy;
3. wall clock to it, the evaluations taken out.

Every ``--eval-every`` timesteps both are paused and evaluated on test I and test II
(deterministic, start jitter 5 / ±10°, ``--episodes`` each, uavrl's batched evaluation
for both); "solved" is the first evaluation with success ≥ ``--target`` on both maps.
This is a measurement of speed, not a choice: nothing is kept or tuned by it. Median
over seeds; a run that never solves within its budget counts as its whole budget and
is marked.

    pip install -c constraints.txt -e ".[bench]"
    python benchmarks/time_to_solve.py [--seeds 0 1 2] [--fields paper geodesic] [--sb3-envs 1 8]
        [--sb3-train-envs 1] [--no-write]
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

from uavrl.config.recipes import Recipe, load_recipe
from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy

ROOT = Path(__file__).resolve().parent.parent
RECIPE = ROOT / "recipes" / "best-sac.yaml"
MAPS = ("test_unfamiliar", "test_sudden_threat")
#: The same learning problem on both sides: none of uavrl's extras.
PLAIN = ["algorithm.guidance.weight=0", "algorithm.smoothness.temporal=0", "algorithm.smoothness.spatial=0",
         "algorithm.n_steps=1", "training.select.every=0"]
#: The fields compared: the paper's (local inputs) and best-sac.yaml's own (map-wide).
FIELDS = {"paper": ["env.attraction=paper", "env.route_preview=0"], "geodesic": []}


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

    def check(self, step: int, policy: nn.Module) -> bool:
        """Evaluate at the cadence; True once both maps reach the target."""
        if step < self.next_eval:
            return False
        self.next_eval = step + self.every
        t = time.perf_counter()
        ok = all(evaluate_policy(policy, m, EvaluationRequest(episodes=self.episodes, mode="deterministic",
                 jitter_radius=5.0, jitter_heading_deg=10.0, env=self.recipe.env,
                 seed=7))["success_rate"] >= self.target for m in MAPS)
        self.paused += time.perf_counter() - t
        if ok and self.solved is None:
            self.solved = (time.perf_counter() - self.t0 - self.paused, step)
        return self.solved is not None

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0 - self.paused


def recipe_for(field: str, seed: int, args, extra: tuple[str, ...] = ()) -> Recipe:
    return load_recipe(RECIPE, [*PLAIN, *FIELDS[field], f"training.seed={seed}", *args.overrides, *extra])


def gym_kwargs(recipe: Recipe) -> dict:
    return recipe.env.env_kwargs(gamma=recipe.algorithm.gamma)


def sb3_schedule(n_envs: int, ratio: float) -> tuple[int, int]:
    """SB3's (train_freq, gradient_steps) for ``ratio`` updates per timestep with ``n_envs``
    envs (each SB3 step is ``n_envs`` timesteps)."""
    per_step = n_envs * ratio
    return (1, max(1, round(per_step))) if per_step >= 1 else (max(1, round(1 / per_step)), 1)


def settings(recipe: Recipe, n_envs: list[int]) -> str:
    a, e = recipe.algorithm, recipe.env
    lines = [f"- both: SAC, actor and critics {list(recipe.network.actor)}, lr {a.lr:g}, batch {a.batch_size}, "
             f"buffer {a.buffer_size:,}, learning starts {a.learning_starts:,}, gamma {a.gamma:g}, tau {a.tau:g}, "
             f"{a.updates_per_step:g} updates per timestep, curriculum "
             + " then ".join(f"{s.label} {s.timesteps:,}" for s in recipe.curriculum)
             + f"; reward: the field's potential difference (eqs. 23-24) with the action-rate penalty "
             f"{e.action_rate_penalty:g}; "
             "no teacher, no CAPS, one-step targets, no policy selection",
             f"- uavrl: {e.num_envs} UAVs per env step (TorchRL collector, batched env)"]
    for n in n_envs:
        freq, steps = sb3_schedule(n, a.updates_per_step)
        lines.append(f"- Stable-Baselines3 {n} env{'s' if n > 1 else ''}: train_freq {freq}, gradient_steps {steps} "
                     "(through uavrl's gymnasium view)")
    return "\n".join(lines)


def run_uavrl(field: str, seed: int, args) -> tuple[float, int, bool]:
    from uavrl.learning.train import train

    recipe = recipe_for(field, seed, args, ("tracking.enabled=false", "training.progress=false", "evaluation.scenarios=[]",
                                            f"training.log_every={args.eval_every // 4}",
                                            "training.output_dir=outputs/bench-time-to-solve"))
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


def sb3_envs(recipe: Recipe, scenario, n_envs: int, seed: int):
    import gymnasium
    from stable_baselines3.common.env_util import make_vec_env

    import uavrl  # noqa: F401 - registers the gymnasium env

    kwargs = gym_kwargs(recipe)
    if n_envs == 1:
        return gymnasium.make("uavrl/RoutePlanning-v0", scenario=scenario, **kwargs)
    return make_vec_env("uavrl/RoutePlanning-v0", n_envs=n_envs, seed=seed, env_kwargs={"scenario": scenario, **kwargs})


def run_sb3(recipe: Recipe, seed: int, n_envs: int, args) -> tuple[float, int, bool]:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    a = recipe.algorithm
    clock = Clock(recipe, args.target, args.episodes, args.eval_every)
    policy = None

    class Check(BaseCallback):
        def __init__(self, offset: int) -> None:
            super().__init__()
            self.offset = offset

        def _on_step(self) -> bool:
            return not clock.check(self.offset + self.num_timesteps, policy)

    stages = [(s.scenario, s.timesteps) for s in recipe.curriculum]
    freq, steps = sb3_schedule(n_envs, a.updates_per_step)
    model = SAC("MlpPolicy", sb3_envs(recipe, stages[0][0], n_envs, seed), learning_rate=a.lr,
                buffer_size=a.buffer_size, learning_starts=a.learning_starts, batch_size=a.batch_size, tau=a.tau,
                gamma=a.gamma, train_freq=freq, gradient_steps=steps,
                policy_kwargs={"net_arch": list(recipe.network.actor)}, seed=seed, device="cpu", verbose=0)
    policy = SB3Policy(model)
    done = 0
    for k, (scenario, n) in enumerate(stages):
        if k:
            model.set_env(sb3_envs(recipe, scenario, n_envs, seed))
        model.learn(total_timesteps=n, callback=Check(done), reset_num_timesteps=True)
        done += n
        if clock.solved:
            break
    return (clock.solved[0], clock.solved[1], True) if clock.solved else (clock.elapsed(), done, False)


def env_rate(recipe: Recipe, side: str, n: int, seconds: float) -> float:
    """UAV-steps per second of random actions on stage II's maps: uavrl's batched env
    (``side='uavrl'``) or SB3's vectorised gymnasium view."""
    import numpy as np

    scenario = recipe.curriculum[-1].scenario
    if side == "uavrl":
        from uavrl.world.stack import make_env

        env = make_env(scenario, batch_size=n, seed=0, **gym_kwargs(recipe))
        td = env.reset()
        gen = torch.Generator().manual_seed(0)
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            td["action"] = torch.rand(n, 1, generator=gen) * 2 - 1
            _, td = env.step_and_maybe_reset(td)
            steps += n
        return steps / (time.perf_counter() - t0)
    from stable_baselines3.common.env_util import make_vec_env

    import uavrl  # noqa: F401

    venv = make_vec_env("uavrl/RoutePlanning-v0", n_envs=n, seed=0,
                        env_kwargs={"scenario": scenario, **gym_kwargs(recipe)})
    venv.reset()
    rng = np.random.default_rng(0)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        venv.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
        steps += n
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--fields", nargs="+", choices=list(FIELDS), default=list(FIELDS))
    ap.add_argument("--sb3-envs", type=int, nargs="*", default=[1, 8], help="SB3 env counts whose steps/s are timed")
    ap.add_argument("--sb3-train-envs", type=int, nargs="*", default=[1],
                    help="SB3 env counts trained to a solved policy (each a run per field and seed)")
    ap.add_argument("--eval-every", type=int, default=2000)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--target", type=float, default=0.95)
    ap.add_argument("--rate-seconds", type=float, default=5.0, help="seconds each env-throughput figure is timed")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE overrides of best-sac.yaml, for both sides")
    args = ap.parse_args()
    def sb3_side(n: int) -> str:
        return f"SB3 {n} env{'s' if n > 1 else ''}"

    sides = ["uavrl"] + [sb3_side(n) for n in args.sb3_envs]
    trained = ["uavrl"] + [sb3_side(n) for n in args.sb3_train_envs]
    base = recipe_for(args.fields[0], 0, args)
    rates = {}
    for field in args.fields:
        r = recipe_for(field, 0, args)
        rates[field, "uavrl"] = env_rate(r, "uavrl", r.env.num_envs, args.rate_seconds)
        for n, side in zip(args.sb3_envs, sides[1:], strict=True):
            rates[field, side] = env_rate(r, "sb3", n, args.rate_seconds)
    results: dict[tuple[str, str], list[tuple[float, int, bool]]] = {}
    for field in args.fields:
        for seed in args.seeds:
            recipe = recipe_for(field, seed, args)
            results.setdefault((field, "uavrl"), []).append(run_uavrl(field, seed, args))
            for n in args.sb3_train_envs:
                results.setdefault((field, sb3_side(n)), []).append(run_sb3(recipe, seed, n, args))
            print({k: v[-1] for k, v in results.items() if k[0] == field}, flush=True)

    def cell(v: list[tuple[float, int, bool]], i: int, fmt: str) -> str:
        med = statistics.median(x[i] for x in v)
        per = ", ".join(fmt.format(x[i]) + ("" if x[2] else "*") for x in v)
        return f"{fmt.format(med)} ({per})"

    lines = [
        "## Time to a solved policy, beside Stable-Baselines3",
        "",
        f"`python benchmarks/time_to_solve.py` (seeds {args.seeds}; torch threads {torch.get_num_threads()}). The same "
        f"learning problem on both sides, on each field; evaluated every {args.eval_every:,} timesteps on both test "
        f"maps (deterministic, start jitter 5 / ±10°, {args.episodes} episodes each), the clock stopped meanwhile; "
        f"solved: success ≥ {args.target:.0%} on both maps. Median over seeds, each seed in brackets; * never solved "
        "within its budget (counted as its whole budget).",
        "",
        settings(base, sorted(set(args.sb3_envs) | set(args.sb3_train_envs))),
        "",
        "| field | env steps per second (random actions, stage II maps) | UAV-steps / s |",
        "|---|---|---:|",
        *(f"| {field} | {side}{' (' + str(base.env.num_envs) + ' UAVs per step)' if side == 'uavrl' else ''} | "
          f"{rates[field, side]:,.0f} |" for field in args.fields for side in sides),
        "",
        "| field | side | timesteps to solved | wall clock to solved (s) |",
        "|---|---|---:|---:|",
        *(f"| {field} | {side} | {cell(results[field, side], 1, '{:,}')} | {cell(results[field, side], 0, '{:.0f}')} |"
          for field in args.fields for side in trained),
    ]
    publish("time-to-solve", "\n".join(lines), not args.no_write)


if __name__ == "__main__":
    main()

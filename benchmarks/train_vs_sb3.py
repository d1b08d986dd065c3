"""Training speed beside Stable-Baselines3: SB3's SAC on uavrl's gymnasium view and
uavrl's SAC from a recipe, same networks, batch, learning starts and one update per
step, the same number of timesteps on train_open, run side by side.

    pip install -c constraints.txt -e ".[bench]"
    python benchmarks/train_vs_sb3.py [--timesteps 3000] [--hidden 512 512 512]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

ROOT_RECIPE = "recipes/sac-v2.yaml"


def run_sb3(timesteps: int, hidden: list[int], learning_starts: int, seed: int, n_envs: int = 1) -> float:
    import gymnasium
    from stable_baselines3 import SAC

    import uavrl  # noqa: F401 - registers the env

    t0 = time.perf_counter()  # construction included, as uavrl's train() includes its own
    if n_envs == 1:
        env = gymnasium.make("uavrl/RoutePlanning-v0", scenario="train_open")
    else:  # SB3's vectorised form: one env step of n_envs envs, then n_envs updates (-1)
        from stable_baselines3.common.env_util import make_vec_env

        env = make_vec_env("uavrl/RoutePlanning-v0", n_envs=n_envs, seed=seed, env_kwargs={"scenario": "train_open"})
    model = SAC(
        "MlpPolicy", env, learning_rate=3e-4, buffer_size=1_000_000, learning_starts=learning_starts,
        batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1 if n_envs == 1 else -1,
        policy_kwargs={"net_arch": list(hidden)}, seed=seed, device="cpu", verbose=0,
    )
    model.learn(total_timesteps=timesteps)
    return timesteps / (time.perf_counter() - t0)


def run_uavrl(timesteps: int, hidden: list[int], learning_starts: int, seed: int, extra: list[str]) -> float:
    from uavrl.config.recipes import load_recipe
    from uavrl.learning.train import train

    recipe = load_recipe(
        ROOT_RECIPE,
        [f"network.actor={hidden}", f"network.critic={hidden}", "env.num_envs=1", "algorithm.updates_per_step=1",
         f"algorithm.learning_starts={learning_starts}", "algorithm.batch_size=256",
         f"curriculum=[{{scenario: train_open, timesteps: {timesteps}}}]", "evaluation.scenarios=[]",
         "tracking.enabled=false", "training.progress=false", f"training.seed={seed}",
         "training.output_dir=outputs/bench-sb3", f"training.checkpoint_every={10 * timesteps}", *extra],
    )
    t0 = time.perf_counter()
    train(recipe)
    return timesteps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--timesteps", type=int, default=3000)
    ap.add_argument("--learning-starts", type=int, default=1000)
    ap.add_argument("--hidden", type=int, nargs="+", default=[512, 512, 512])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--parallel", type=int, default=0,
                    help="also run both with this many envs (UAVs) per env step, one update per timestep kept")
    args = ap.parse_args()
    cases = {
        "Stable-Baselines3 SAC (gymnasium view)": lambda s: run_sb3(args.timesteps, args.hidden, args.learning_starts, s),
        "uavrl sac_v2 (recipe)": lambda s: run_uavrl(args.timesteps, args.hidden, args.learning_starts, s, []),
        "uavrl sac_v2, training.precision=bf16": lambda s: run_uavrl(args.timesteps, args.hidden, args.learning_starts, s, ["training.precision=bf16"]),
        "uavrl sac_v2, training.compile=true": lambda s: run_uavrl(args.timesteps, args.hidden, args.learning_starts, s, ["training.compile=true"]),
    }
    if args.parallel > 1:
        n = args.parallel
        cases[f"Stable-Baselines3 SAC, {n} envs (DummyVecEnv)"] = lambda s: run_sb3(
            args.timesteps, args.hidden, args.learning_starts, s, n_envs=n)
        cases[f"uavrl sac_v2, {n} UAVs per env step"] = lambda s: run_uavrl(
            args.timesteps, args.hidden, args.learning_starts, s, [f"env.num_envs={n}"])
    res: dict[str, list[float]] = {k: [] for k in cases}
    for r in range(args.rounds):
        for name, fn in cases.items():
            v = fn(r)
            res[name].append(v)
            print(f"round {r + 1} {name:45s} {v:7.1f} timesteps/s", flush=True)
    med = {k: statistics.median(v) for k, v in res.items()}
    sb3 = med["Stable-Baselines3 SAC (gymnasium view)"]
    lines = [
        "## Training speed beside Stable-Baselines3" + ("" if args.hidden == [512, 512, 512] else f", networks {args.hidden}"),
        "",
        f"SAC on `train_open`, {args.timesteps:,} timesteps, networks {args.hidden}, batch 256, learning starts "
        f"{args.learning_starts}, one gradient update per timestep, one UAV (no parallel envs) unless a row says so, CPU, torch threads "
        f"{torch.get_num_threads()}. Each run is timed whole, construction to end: SB3's `SAC(...)` and `learn`, "
        f"uavrl's `train(recipe)` (env, networks, end-of-run model and plots; with compile, the compilation too). "
        f"Medians of {args.rounds} interleaved rounds (per-round values in brackets).",
        "",
        "| run | timesteps/s | vs SB3 |",
        "|---|---:|---:|",
    ]
    for k, v in med.items():
        rounds = ", ".join(f"{x:.1f}" for x in res[k])
        lines.append(f"| {k} | {v:.1f} ({rounds}) | {v / sb3:.2f}x |")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        from _report import write_section

        # Table 1's setting (3 x 512) has its own section; other sizes get theirs.
        section = "train_vs_sb3" if args.hidden == [512, 512, 512] else "train_vs_sb3_" + "x".join(map(str, args.hidden))
        write_section(section, text)


if __name__ == "__main__":
    main()

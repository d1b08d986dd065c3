"""UAV-steps per second: the stacked env (world + APF transforms, TorchRL) for several N,
beside the bare batched torch step of the same world and a per-UAV gymnasium loop.

    python benchmarks/env_throughput.py [--seconds 2] [--sizes 1 64 1024 4096]

The stacked env is timed on the paper's field and on the geodesic one (`env.attraction`).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium
import numpy as np
import torch

import uavrl  # noqa: F401 - registers the gymnasium env
from uavrl import make_env
from uavrl.world.kernel import WorldKernel

SCENARIO = "test_sudden_threat"


def bare_world(n: int, compile_kernel: bool = False):
    """The world's step as plain batched torch (``uavrl.world.kernel``): physics, probes, observation, reward."""
    env = make_env(SCENARIO, batch_size=n, seed=0)
    kernel = WorldKernel(env.base_env, compile=compile_kernel)
    td = env.reset()
    start = kernel.state_from(td)
    state = {"s": start}

    def step(action):
        s, _, outcome = kernel.step(state["s"], action)
        kernel.observation(s)
        # Keep the UAVs in play, as resets would: the cost per step stays that of live UAVs.
        done = outcome != 0
        s.position = torch.where(done, start.position, s.position)
        s.steps = torch.where(done, 0, s.steps)
        state["s"] = s

    return step


def time_loop(fn, seconds: float, min_iters: int = 5, warmup: int = 3) -> tuple[float, int]:
    for _ in range(warmup):
        fn()
    iters, t0 = 0, time.perf_counter()
    while True:
        fn()
        iters += 1
        dt = time.perf_counter() - t0
        if dt >= seconds and iters >= min_iters:
            return dt / iters, iters


def measure_bare(n: int, seconds: float, compile_kernel: bool = False) -> float:
    step = bare_world(n, compile_kernel)
    gen = torch.Generator().manual_seed(0)
    # Compiled kernels need their (re)compilations, for the 0/1-row specialisations, out of the clock.
    per, _ = time_loop(lambda: step(torch.rand(n, 1, generator=gen) * 2 - 1), seconds, warmup=60 if compile_kernel else 3)
    return n / per


def measure_stacked(n: int, seconds: float, compile_probes: bool = False, attraction: str = "paper") -> float:
    env = make_env(SCENARIO, batch_size=n, seed=0, compile_probes=compile_probes, attraction=attraction)
    state = {"td": env.reset()}
    gen = torch.Generator().manual_seed(0)

    def one():
        td = state["td"]
        td["action"] = torch.rand(n, 1, generator=gen) * 2 - 1
        _, state["td"] = env.step_and_maybe_reset(td)

    per, _ = time_loop(one, seconds, warmup=100 if compile_probes else 3)
    return n / per


def measure_gym(seconds: float) -> float:
    env = gymnasium.make("uavrl/RoutePlanning-v0", scenario=SCENARIO)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def one():
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, size=1).astype(np.float32))
        if term or trunc:
            env.reset()

    per, _ = time_loop(one, seconds, min_iters=50)
    return 1 / per


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians are reported")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile rows")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = ap.parse_args()
    torch.manual_seed(0)
    results: dict[str, list[float]] = {}

    def record(key, value):
        results.setdefault(key, []).append(value)
        print(f"{key:32s} {value:12,.0f} UAV-steps/s", flush=True)

    big = max(args.sizes)
    for r in range(args.rounds):
        print(f"round {r + 1}/{args.rounds}")
        record("gym loop (1 UAV)", measure_gym(args.seconds))
        for n in args.sizes:
            record(f"bare N={n}", measure_bare(n, args.seconds))
            record(f"stacked N={n}", measure_stacked(n, args.seconds))
            record(f"geodesic N={n}", measure_stacked(n, args.seconds, attraction="geodesic"))
        if not args.no_compile:
            record(f"bare N={big} compiled", measure_bare(big, args.seconds, compile_kernel=True))
            record(f"stacked N={big} compiled", measure_stacked(big, args.seconds, compile_probes=True))
    med = {k: statistics.median(v) for k, v in results.items()}
    gym = med["gym loop (1 UAV)"]
    rows = [
        "| N | stacked env (UAV-steps/s) | bare torch step (UAV-steps/s) | stacked / bare | stacked / gym loop "
        "| stacked, geodesic field | geodesic / paper's field |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in args.sizes:
        s, b, g = med[f"stacked N={n}"], med[f"bare N={n}"], med[f"geodesic N={n}"]
        rows.append(f"| {n} | {s:,.0f} | {b:,.0f} | {s / b:.2f} | {s / gym:.0f}x | {g:,.0f} | {g / s:.2f} |")
    lines = [
        "## Env throughput",
        "",
        f"Scenario `{SCENARIO}` (5 obstacles, 26 probes, walls), random actions, finished rows reset "
        "(`step_and_maybe_reset`). *Stacked env*: `make_env` (world + APF transforms + TorchRL). "
        "*Bare*: the same physics and observation as plain batched torch calls (`uavrl.world.kernel`, no TensorDict). "
        f"*Gym loop*: the gymnasium view, one UAV per `step`: **{gym:,.0f} steps/s**. "
        "*Geodesic field*: the stacked env with `attraction=\"geodesic\"` (each map's field solved once, "
        "then a lookup per probe; the emergent threat makes a second map). "
        f"Medians of {args.rounds} interleaved rounds of {args.seconds:g} s each.",
        "",
        *rows,
    ]
    if not args.no_compile:
        sc, bc = med[f"stacked N={big} compiled"], med[f"bare N={big} compiled"]
        lines += [
            "",
            f"`torch.compile` of the probe-potential kernel (`make_env(..., compile_probes=True)`), N={big}: "
            f"stacked {sc:,.0f} UAV-steps/s ({sc / med[f'stacked N={big}']:.2f}x eager), "
            f"bare {bc:,.0f} ({bc / med[f'bare N={big}']:.2f}x eager).",
        ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        from _report import write_section

        write_section("env_throughput", text)


if __name__ == "__main__":
    main()

"""Gradient updates per second of each uavrl loss at the paper's network and batch sizes,
beside a hand-written plain-torch SAC update of the same networks.

    python benchmarks/update_throughput.py [--updates 100] [--hidden 512 512 512]
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import statistics
import tempfile
import time

import torch
from tensordict import TensorDict
from torch import nn
from tqdm import tqdm

from uavrl.config.recipes import load_recipe
from uavrl.learning.algos import make_algorithm
from uavrl.world.stack import make_env

OBS, ACT = 33, 1


def batch(n: int, gen: torch.Generator) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.rand(n, OBS, generator=gen),
            "action": torch.rand(n, ACT, generator=gen) * 2 - 1,
            "next": {
                "observation": torch.rand(n, OBS, generator=gen),
                "reward": torch.randn(n, 1, generator=gen),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )


def mlp(inp: int, out: int, hidden: list[int]) -> nn.Sequential:
    layers, d = [], inp
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, out))


class PlainSAC:
    """SAC (v2 form) written out in plain torch: the yardstick."""

    def __init__(self, hidden: list[int], lr: float = 3e-4, gamma: float = 0.99, tau: float = 0.005, fused: bool = False):
        self.actor = mlp(OBS, 2 * ACT, hidden)
        self.q = nn.ModuleList([mlp(OBS + ACT, 1, hidden) for _ in range(2)])
        self.q_target = copy.deepcopy(self.q)
        self.log_alpha = torch.zeros((), requires_grad=True)
        kw = {"fused": True} if fused else {}  # default: what a hand-written update would use
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=lr, **kw)
        self.opt_q = torch.optim.Adam(self.q.parameters(), lr=lr, **kw)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=lr, **kw)
        self.gamma, self.tau, self.target_entropy = gamma, tau, -float(ACT)

    def sample(self, obs):
        loc, raw = self.actor(obs).chunk(2, -1)
        scale = nn.functional.softplus(raw + 0.5413) + 1e-4
        u = loc + scale * torch.randn_like(loc)
        a = torch.tanh(u)
        logp = (-0.5 * ((u - loc) / scale) ** 2 - scale.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = logp - torch.log1p(-a.pow(2) + 1e-6).sum(-1)
        return a, logp

    def update(self, td: TensorDict) -> None:
        obs, act = td["observation"], td["action"]
        nobs, r = td["next", "observation"], td["next", "reward"].squeeze(-1)
        done = td["next", "terminated"].squeeze(-1).float()
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            na, nlogp = self.sample(nobs)
            x = torch.cat((nobs, na), -1)
            qt = torch.min(self.q_target[0](x), self.q_target[1](x)).squeeze(-1) - alpha * nlogp
            y = r + self.gamma * (1 - done) * qt
        x = torch.cat((obs, act), -1)
        q_loss = sum(((q(x).squeeze(-1) - y) ** 2).mean() for q in self.q)
        a, logp = self.sample(obs)
        xa = torch.cat((obs, a), -1)
        for p in self.q.parameters():
            p.requires_grad_(False)
        qa = torch.min(self.q[0](xa), self.q[1](xa)).squeeze(-1)
        for p in self.q.parameters():
            p.requires_grad_(True)
        actor_loss = (alpha * logp - qa).mean()
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        for o in (self.opt_actor, self.opt_q, self.opt_alpha):
            o.zero_grad(set_to_none=True)
        (q_loss + actor_loss + alpha_loss).backward()
        for o in (self.opt_actor, self.opt_q, self.opt_alpha):
            o.step()
        with torch.no_grad():
            for p, pt in zip(self.q.parameters(), self.q_target.parameters(), strict=True):
                pt.lerp_(p, self.tau)


def _sb3_update(hidden: list[int]):
    """One gradient step of Stable-Baselines3's SAC (same networks, batch 256), when the
    optional ``.[bench]`` dependencies are installed; None otherwise."""
    try:
        import gymnasium
        from stable_baselines3 import SAC
    except ImportError:
        return None
    import uavrl  # noqa: F401 - registers the env

    env = gymnasium.make("uavrl/RoutePlanning-v0", scenario="train_open")
    model = SAC("MlpPolicy", env, learning_starts=300, batch_size=256, policy_kwargs={"net_arch": list(hidden)},
                seed=0, device="cpu", verbose=0)
    model.learn(300)  # fills the replay buffer, no update yet
    return lambda _batch: model.train(gradient_steps=1, batch_size=256)


def interleaved_rates(cases: dict, updates: int) -> tuple[dict[str, float], dict[str, float]]:
    """Updates per second of each case, from the median time of single updates taken in
    turn (case 1, case 2, ..., case 1, ...): on a shared, noisy machine every case sees
    the same background load, which blocks of seconds per case do not give. Also the
    seconds of each case's first 3 updates (where ``torch.compile`` compiles)."""
    batches = {label: [mk() for _ in range(8)] for label, (_, mk, _) in cases.items()}
    warmup: dict[str, float] = {}
    for label, (fn, _, _) in cases.items():
        t0 = time.perf_counter()
        for b in batches[label][:3]:
            fn(b)
        warmup[label] = time.perf_counter() - t0
    times: dict[str, list[float]] = {label: [] for label in cases}
    for i in tqdm(range(updates), desc="interleaved updates", leave=False):
        for label, (fn, _, _) in cases.items():
            b = batches[label][i % 8]
            t0 = time.perf_counter()
            fn(b)
            times[label].append(time.perf_counter() - t0)
    return {label: 1.0 / statistics.median(v) for label, v in times.items()}, warmup


def _small_network_table(hidden: list[int], spec, updates: int, gen: torch.Generator) -> list[str]:
    """Eager against ``training.compile`` where TorchRL's per-call overhead, not the
    matmuls, dominates the update: small networks (quick.yaml's)."""
    cases = {}
    for label, extra in [("uavrl sac_v2, eager", []), ("uavrl sac_v2, training.compile", ["training.compile=true"]),
                         ("uavrl td3, eager", []), ("uavrl td3, training.compile", ["training.compile=true"])]:
        name = "td3.yaml" if "td3" in label else "sac-v2.yaml"
        r = load_recipe("recipes/" + name, [f"network.actor={hidden}", f"network.critic={hidden}", "algorithm.batch_size=256", *extra])
        algo = make_algorithm(r, spec, "cpu")
        cases[label] = (algo.update, lambda: batch(256, gen), 256)
    plain = PlainSAC(hidden)
    cases["plain torch SAC (v2 form)"] = (plain.update, lambda: batch(256, gen), 256)
    med, warmup = interleaved_rates(cases, updates)
    out = [
        f"Small networks {hidden}, batch 256, the same method: here TorchRL's per-call Python overhead, "
        "not the matmuls, sets the update time, and `training.compile` removes most of it.",
        "",
        "| update | updates/s | time vs plain-torch SAC | first 3 updates (s) |",
        "|---|---:|---:|---:|",
    ]
    for label in cases:
        out.append(f"| {label} | {med[label]:.1f} | {med['plain torch SAC (v2 form)'] / med[label]:.2f} | {warmup[label]:.1f} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--updates", type=int, default=100, help="timed updates per case, taken in turn")
    ap.add_argument("--small", type=int, nargs="*", default=[64, 64], help="small-network table ('--small' alone: none)")
    ap.add_argument("--hidden", type=int, nargs="+", default=[512, 512, 512])
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    # A fresh inductor cache: the "first 3 updates" column shows a first run's compile time.
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="uavrl-bench-inductor-")
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    hidden = args.hidden
    spec = make_env("train_open").action_spec_unbatched
    root = "recipes/"
    cases = {}
    for label, recipe_file, extra in [
        ("uavrl sac_v2 (SACLoss)", "sac-v2.yaml", []),
        ("uavrl sac, paper form (SACLoss + V)", "sac.yaml", []),
        ("uavrl td3 (TD3Loss)", "td3.yaml", []),
        ("uavrl sac_v2, bf16 autocast", "sac-v2.yaml", ["training.precision=bf16"]),
        ("uavrl sac_v2, training.compile", "sac-v2.yaml", ["training.compile=true"]),
    ]:
        r = load_recipe(root + recipe_file, [f"network.actor={hidden}", f"network.critic={hidden}", *extra])
        algo = make_algorithm(r, spec, "cpu")
        bs = r.algorithm.batch_size
        cases[label] = (algo.update, (lambda bs=bs: batch(bs, gen)), bs)
    plain = PlainSAC(hidden)
    cases["plain torch SAC (v2 form)"] = (plain.update, lambda: batch(256, gen), 256)
    plain_fused = PlainSAC(hidden, fused=True)
    cases["plain torch SAC, fused Adam"] = (plain_fused.update, lambda: batch(256, gen), 256)
    sb3 = _sb3_update(hidden)
    if sb3 is not None:
        cases["Stable-Baselines3 SAC train() step"] = (sb3, lambda: None, 256)
    ppo_r = load_recipe(root + "ppo.yaml", [f"network.actor={hidden}", f"network.critic={hidden}", "algorithm.ppo.epochs=1"])
    ppo = make_algorithm(ppo_r, spec, "cpu")

    def ppo_minibatch_update(td):
        out = ppo.loss(td)
        total = out["loss_objective"] + out["loss_critic"]
        ppo.optimisers["all"].zero_grad()
        total.backward()
        ppo.optimisers["all"].step()

    def ppo_batch():
        td = batch(64, gen)
        with torch.no_grad():
            td = ppo.actor(td)
            ppo.advantage(td)
        return td

    cases["uavrl ppo minibatch (ClipPPOLoss)"] = (ppo_minibatch_update, ppo_batch, 64)
    med, warmup = interleaved_rates(cases, args.updates)
    for label, v in med.items():
        print(f"{label:40s} {v:8.1f} updates/s", flush=True)
    plain_rate = med["plain torch SAC (v2 form)"]
    lines = [
        "## Update throughput",
        "",
        f"Gradient updates per second, networks {hidden}, each algorithm at its Table 1 batch size, "
        f"random batches (no env), CPU; the median of {args.updates} single updates per case, the cases taken in turn. "
        "Time ratio = plain-torch update rate / this rate (the target for uavrl's SAC: at most 1.3). "
        "uavrl's optimisers are torch's fused Adam; the plain-torch yardstick uses the default Adam, "
        "and a second plain row the fused one. *First 3 updates*: their seconds, with a cold compile cache "
        "(where `training.compile` compiles).",
        "",
        "| update | batch | updates/s | time vs plain-torch SAC | first 3 updates (s) |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, (_, _, bs) in cases.items():
        lines.append(f"| {label} | {bs} | {med[label]:.1f} | {plain_rate / med[label]:.2f} | {warmup[label]:.1f} |")
    if args.small:
        lines += ["", *_small_network_table(args.small, spec, args.updates, gen)]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        from _report import write_section

        write_section("update_throughput", text)


if __name__ == "__main__":
    main()

"""uavrl export: the exported policy and planner against uavrl's own actions and routes."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from uavrl import make_env
from uavrl.cli import main
from uavrl.config.recipes import load_recipe, recipe_to_dict
from uavrl.evaluation.actors import deterministic_action_fn
from uavrl.evaluation.evaluate import evaluation_policy
from uavrl.learning.algos import make_algorithm
from uavrl.records.checkpoint import save_checkpoint
from uavrl.reporting.export import export, read_metadata
from uavrl.world.kernel import WorldKernel
from uavrl.world.physics import OUTCOME

ort = pytest.importorskip("onnxruntime", reason="the [export] extra is not installed")
ROOT = Path(__file__).resolve().parent.parent


def _policy_file(tmp_path, algo_name: str, *overrides: str) -> tuple[Path, torch.nn.Module]:
    """An (untrained, seeded) policy saved as uavrl saves one: model.pt with its recipe."""
    recipe = load_recipe(ROOT / "recipes" / "quick.yaml",
                         [f"algorithm.name={algo_name}", "network.actor=[32, 32]", "network.critic=[32]", *overrides])
    torch.manual_seed(1)
    algo = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
    path = tmp_path / f"{algo_name}{len(overrides)}.pt"
    save_checkpoint({"recipe": recipe_to_dict(recipe), "actor": algo.actor.state_dict(), "algorithm": algo_name}, path)
    return path, algo.actor


def _observations(n_per: int = 50, steps: int = 40, observe_previous_action: bool = False) -> torch.Tensor:
    """Observations from random-action rollouts on the four paper scenarios and random maps."""
    obs = []
    maps = ["train_open", "train_obstacles", "test_unfamiliar", "test_sudden_threat",
            {"random_obstacles": {"count": 4, "radius": [20, 35], "head_on": 0.5}}]
    for i, sc in enumerate(maps):
        env = make_env(sc, batch_size=[n_per], seed=i, observe_previous_action=observe_previous_action)
        td = env.reset()
        gen = torch.Generator().manual_seed(i)
        for _ in range(steps):
            obs.append(td["observation"])
            td["action"] = torch.rand(n_per, 1, generator=gen) * 2 - 1
            td = step_mdp(env.step(td))
            # rows that ended restart, so late steps still see live episodes
            td = env.reset(td.set("_reset", td["done"])) if td["done"].any() else td
    return torch.cat(obs)


def _run_onnx(path: Path, feed: dict[str, np.ndarray], names: list[str]) -> list[np.ndarray]:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    return sess.run(names, feed)


@pytest.mark.parametrize(("attractive", "repulsive"), [("improved", "improved"), ("classic", "improved"),
                                                     ("classic", "classic")])
def test_planner_graph_observes_what_the_env_observes(attractive, repulsive):
    """The planner's observation (the lean form with improved repulsion, either
    attraction; the shared functions with classic repulsion) equals make_env's on rollouts of every map, and
    uavrl's assembly on states anywhere in the map, inside circles included."""
    from uavrl.reporting.export import PlannerGraph, PolicyGraph
    from uavrl.world.kernel import assemble_observation
    from uavrl.world.transforms import probe_potentials

    overrides = [f"env.apf.repulsive={repulsive}", f"env.apf.attractive={attractive}", "env.observe_previous_action=true"]
    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", overrides)
    torch.manual_seed(0)
    actor = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu").actor
    planner = PlannerGraph(PolicyGraph(actor), recipe, (300.0, 300.0)).eval()
    assert planner.lean == (repulsive == "improved")
    maps = ["train_obstacles", "test_sudden_threat", {"random_obstacles": {"count": 4, "radius": [20, 35], "head_on": 0.5}}]
    for i, sc in enumerate(maps):
        env = make_env(sc, batch_size=[64], seed=i, apf=recipe.env.apf, observe_previous_action=True)
        td = env.reset()
        gen = torch.Generator().manual_seed(i)
        for _ in range(60):
            steps = td["steps"]
            got = planner.observation(td["position"], td["heading"], td["goal"], td["obstacle_center"],
                                      td["obstacle_radius"], td["obstacle_appear_at"] <= steps,
                                      steps.float() / env.base_env.params.max_steps, td["prev_action"])
            assert (got - td["observation"]).abs().max() <= 1e-4
            td["action"] = torch.rand(64, 1, generator=gen) * 2 - 1
            td = step_mdp(env.step(td))
            td = env.reset(td.set("_reset", td["done"])) if td["done"].any() else td
    g = torch.Generator().manual_seed(1)
    n, k = 5000, 5
    # anywhere a live UAV can be (the contract: inside the map, range and previous action
    # in their ranges; inside circles included), headings unwrapped
    state = [torch.rand(n, 2, generator=g) * 299.8 + 0.1, (torch.rand(n, 1, generator=g) - 0.5) * 12.0,
             torch.rand(n, 2, generator=g) * 300, torch.rand(n, k, 2, generator=g) * 300,
             torch.rand(n, k, generator=g) * 40 + 5, torch.rand(n, k, generator=g) > 0.4,
             torch.rand(n, 1, generator=g)]
    prev = torch.rand(n, 1, generator=g) * 2 - 1
    potential = probe_potentials(*state[:6], planner.offsets, planner.size, planner.apf)
    ref = assemble_observation(*state, potential, planner.size, planner.size_t, planner.diagonal, prev)
    assert (planner.observation(*state, prev) - ref).abs().max() <= 1e-4


@pytest.mark.parametrize("step_length", [1.0, 2.5])
def test_planner_step_flies_as_physics_fly(step_length):
    """The planner's own step (fewer nodes than physics.fly) turns, wraps into [-pi, pi)
    and flies as the env does, headings far outside [-pi, pi) included."""
    import math

    from uavrl.reporting.export import PlannerGraph, PolicyGraph
    from uavrl.world.physics import fly

    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", [f"env.world.step_length={step_length}"])
    actor = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu").actor
    planner = PlannerGraph(PolicyGraph(actor), recipe, (300.0, 300.0)).eval()
    assert planner.lean and planner.policy.unit_bounds
    g = torch.Generator().manual_seed(0)
    pos, heading = torch.rand(4000, 2, generator=g) * 300, (torch.rand(4000, 1, generator=g) - 0.5) * 20
    heading[:4] = torch.tensor([[math.pi], [-math.pi], [0.0], [3 * math.pi]])
    action = torch.rand(4000, 1, generator=g) * 2 - 1
    action[:4] = 0.0
    got_pos, got_heading = planner._lean_fly(pos, heading, action)
    ref_pos, ref_heading = fly(pos, heading, action, planner.turn_limit, step_length)
    assert (got_pos - ref_pos).abs().max() <= 1e-4
    diff = torch.remainder(got_heading - ref_heading + math.pi, 2 * math.pi) - math.pi
    assert diff.abs().max() <= 1e-5
    assert bool(((got_heading >= -math.pi - 1e-6) & (got_heading < math.pi)).all())  # to float32's rounding


@pytest.mark.parametrize("algo_name", ["sac_v2", "td3", "ppo"])
def test_exported_policy_equals_the_deterministic_action(tmp_path, algo_name):
    src, actor = _policy_file(tmp_path, algo_name)
    obs = _observations()
    assert obs.shape[0] >= 10_000
    with torch.no_grad():
        ref = evaluation_policy(actor, "deterministic")(
            __import__("tensordict").TensorDict({"observation": obs}, [obs.shape[0]]))["action"]
    onnx_file = tmp_path / "policy.onnx"
    assert main(["export", str(src), "--out", str(onnx_file)]) == 0
    (got,) = _run_onnx(onnx_file, {"observation": obs.numpy()}, ["action"])
    assert np.abs(got - ref.numpy()).max() <= 1e-5
    meta = read_metadata(onnx_file)
    assert meta["graph"] == "policy" and meta["algorithm"] == algo_name and meta["inputs"] == ["observation"]
    assert meta["input_class"] == "local" and meta["flight_inputs"].startswith("33 inputs: 26 probe potentials of the paper's")
    if algo_name == "sac_v2":  # .pt2, loaded by torch alone (uavrl blocked in that process)
        pt2 = tmp_path / "policy.pt2"
        export(src, pt2)
        np.save(tmp_path / "obs.npy", obs[:500].numpy())
        code = ("import sys; sys.modules['uavrl'] = None\nimport numpy as np, torch\n"
                f"ep = torch.export.load({str(pt2)!r})\n"
                f"a = ep.module()(torch.from_numpy(np.load({str(tmp_path / 'obs.npy')!r})))\n"
                f"np.save({str(tmp_path / 'a.npy')!r}, a.detach().numpy())\n")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-2000:]
        assert np.abs(np.load(tmp_path / "a.npy") - ref[:500].numpy()).max() <= 1e-5


def _uavrl_route(actor, scenario, observe_previous_action: bool, attraction: str = "paper", preview: float = 0.0):
    """uavrl's own deterministic route at batch 1 (positions per step, outcome) and the env's tensors."""
    from uavrl.world.geodesic import GeodesicFields

    env = make_env(scenario, batch_size=1, seed=0, observe_previous_action=observe_previous_action,
                   attraction=attraction, route_preview=preview)
    geodesic = GeodesicFields(env.base_env.size) if attraction == "geodesic" else None
    kernel = WorldKernel(env.base_env, observe_previous_action=observe_previous_action, geodesic=geodesic,
                         route_preview=preview)
    td = env.reset()
    state = kernel.state_from(td)
    act = deterministic_action_fn(actor)
    route = [state.position[0].clone()]
    with torch.no_grad():
        for _ in range(env.base_env.params.max_steps):
            state, _, outcome = kernel.step(state, act(kernel.observation(state)))
            route.append(state.position[0].clone())
            if int(outcome) != OUTCOME["flying"]:
                break
    return torch.stack(route).numpy(), int(outcome), td, env.base_env


def _deploy_block(name: str) -> str:
    """The code of docs/deploy.md's block marked ``<!-- NAME -->``."""
    text = (ROOT / "docs" / "deploy.md").read_text()
    return re.search(rf"<!-- {re.escape(name)} -->\s*```python\n(.*?)```", text, re.S).group(1)


def _numpy_field():
    """docs/deploy.md's numpy ``geodesic_field`` (the on-board solve of a geodesic planner's input)."""
    space: dict = {}
    exec(_deploy_block("example: field"), space)  # noqa: S102 - the doc's own code, run as written
    return space["geodesic_field"]


def _onnx_route(path: Path, td, world, k: int, observe_previous_action: bool):
    """The same flight through the exported planner in ONNX Runtime; outcome from uavrl's physics.
    A geodesic planner is fed docs/deploy.md's numpy field, solved again when a circle appears."""
    from uavrl.world.physics import crashed, outcome_of, reached

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    meta = read_metadata(path)
    assert meta["input_class"] == ("map-wide" if "field" in meta["inputs"] else "local")
    field_of = _numpy_field() if "field" in meta["inputs"] else None
    k0 = td["obstacle_center"].shape[1]
    center = np.zeros((1, k, 2), np.float32)
    radius = np.zeros((1, k), np.float32)
    appear = np.full((1, k), np.iinfo(np.int64).max)
    center[:, :k0] = td["obstacle_center"].numpy()
    radius[:, :k0] = np.nan_to_num(td["obstacle_radius"].numpy(), neginf=0.0)
    appear[:, :k0] = td["obstacle_appear_at"].numpy()
    pos, heading, goal = td["position"].numpy(), td["heading"].numpy(), td["goal"].numpy()
    prev = np.zeros((1, 1), np.float32)
    route, max_steps, solved = [pos[0].copy()], world.params.max_steps, {}
    for step in range(max_steps):
        feed = {"position": pos, "heading": heading, "goal": goal, "obstacle_center": center,
                "obstacle_radius": radius, "obstacle_active": appear <= step,
                "range_used": np.array([[step / max_steps]], np.float32)}
        if observe_previous_action:
            feed["prev_action"] = prev
        if field_of is not None:  # solved again only when a circle appears, as on board
            live = appear[0] <= step
            if live.tobytes() not in solved:
                circles = [(*center[0, i], radius[0, i]) for i in range(k) if live[i]]
                f = meta["field"]
                solved[live.tobytes()] = field_of(goal[0], circles, tuple(meta["map_size"]), f["cells"], f["margin"],
                                                  f["band_cost"])[None]
            feed["field"] = solved[live.tobytes()]
        prev, pos, heading = sess.run(["action", "next_position", "next_heading"], feed)
        route.append(pos[0].copy())
        p = torch.from_numpy(pos)
        active = torch.from_numpy(appear <= step + 1)
        crash = crashed(p, torch.from_numpy(center), torch.from_numpy(radius), active, world.size)
        success = reached(p, td["goal"], world.scenario.target.radius)
        outcome, done = outcome_of(crash, success, torch.tensor([[step + 1 >= max_steps]]))
        if bool(done):
            break
    return np.stack(route), int(outcome)


@pytest.mark.long
@pytest.mark.parametrize(("observe", "attraction", "preview"),
                         [(False, "paper", 0.0), (True, "paper", 0.0), (True, "geodesic", 0.0), (True, "geodesic", 10.0)])
def test_exported_planner_flies_uavrl_s_route(tmp_path, observe, attraction, preview):
    algo_name, suffix = ("sac_v2", ".onnx") if observe else ("td3", ".onnx")
    src, actor = _policy_file(tmp_path, algo_name, f"env.observe_previous_action={str(observe).lower()}",
                              f"env.attraction={attraction}", f"env.route_preview={preview}")
    out = tmp_path / f"planner{suffix}"
    assert main(["export", str(src), "--out", str(out), "--graph", "planner", "--max-obstacles", "6"]) == 0
    meta = read_metadata(out)
    assert meta["max_obstacles"] == 6 and meta["map_size"] == [300.0, 300.0] and meta["turn_limit_deg"] == 15.0
    assert meta["apf"]["rho0"] == 15.0 and ("prev_action" in meta["inputs"]) == observe
    assert meta["attraction"] == attraction and ("field" in meta["inputs"]) == (attraction == "geodesic")
    assert meta["route_preview"] == preview and meta["observation_size"] == 33 + int(observe) + (2 if preview else 0)
    if attraction == "geodesic":
        assert meta["field"] == {"shape": [101, 101], "cells": 100, "margin": 5.0, "band_cost": 4.0, "solver": "stencil"}
    scenarios = ["test_sudden_threat", {"target": {"position": [250, 260]},
                                        "obstacles": [{"center": [120, 130], "radius": 30}, {"center": [200, 150], "radius": 25}]}]
    for sc in scenarios[:1] if preview else scenarios:  # the preview: test II only (its threat), to keep CI short
        ref, ref_outcome, td, world = _uavrl_route(actor, sc, observe, attraction, preview)
        got, outcome = _onnx_route(out, td, world, 6, observe)
        assert got.shape == ref.shape and np.abs(got - ref).max() <= 1e-3
        assert outcome == ref_outcome
    if observe:  # the file docs/deploy.md's example flies (it feeds prev_action and field when the graph has them)
        _run_deploy_example(tmp_path, out)


def _run_deploy_example(tmp_path, planner: Path) -> None:
    """docs/deploy.md's example, as written, in a process where torch cannot be imported."""
    code = _deploy_block("example")
    assert len(code.strip().splitlines()) <= 35
    code = _deploy_block("example: field") + "\n\n" + code
    if planner.name != "planner.onnx":
        (tmp_path / "planner.onnx").write_bytes(planner.read_bytes())
    block = tmp_path / "block"
    block.mkdir()
    (block / "torch.py").write_text("raise ImportError('no torch on board')\n")
    (tmp_path / "fly.py").write_text(code)
    r = subprocess.run([sys.executable, "fly.py"], cwd=tmp_path, capture_output=True, text=True,
                       env={"PYTHONPATH": str(block), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert re.search(r"(arrived|crashed|out of range) after \d+ steps", r.stdout), r.stdout


def test_bad_input_is_one_line_exit_2_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    src, _ = _policy_file(tmp_path, "sac_v2")
    yaml_file = ROOT / "recipes" / "quick.yaml"
    cases = [
        ([str(src), "--out", str(tmp_path / "o" / "p.tflite")], "unknown format '.tflite'"),
        ([str(tmp_path / "missing.pt"), "--out", str(tmp_path / "o" / "p.onnx")], "missing.pt: no such file"),
        ([str(yaml_file), "--out", str(tmp_path / "o" / "p.pt2")], "not a uavrl policy"),
        ([str(src), "--out", str(tmp_path / "o" / "p.onnx"), "--graph", "planner", "--max-obstacles", "2"],
         "--max-obstacles: 2 is fewer than the 5 obstacles"),
    ]
    for args, message in cases:
        capsys.readouterr()
        assert main(["export", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
        out_dir = tmp_path / "o"
        assert not out_dir.exists() or list(out_dir.iterdir()) == []


def test_numpy_field_of_the_deploy_doc_is_uavrl_s(tmp_path):
    """docs/deploy.md's numpy geodesic_field against uavrl's on the paper's test maps (test
    II's threat absent and present) and random maps, to 1e-4 of the distance."""
    from uavrl.world.geodesic import geodesic_field
    from uavrl.world.scenarios import generate_scenario, get_scenario

    field_of = _numpy_field()
    maps = [get_scenario("test_unfamiliar"), get_scenario("test_sudden_threat"), get_scenario("train_open"),
            *(generate_scenario(seed) for seed in (11, 12))]
    for sc in maps:
        goal = sc.target.position or (270.0, 250.0)
        for late in sorted({o.appear_at for o in sc.obstacles} | {0}):
            obs = [o for o in sc.obstacles if o.appear_at <= late]
            k = max(len(obs), 1)
            center, radius, active = torch.zeros(1, k, 2), torch.zeros(1, k), torch.zeros(1, k, dtype=torch.bool)
            for i, o in enumerate(obs):
                center[0, i], radius[0, i], active[0, i] = torch.tensor(o.center), o.radius, True
            ref = geodesic_field(torch.tensor([goal]), center, radius, active, sc.size)[0].numpy()
            got = field_of(goal, [(*o.center, o.radius) for o in obs], sc.size)
            assert got.shape == ref.shape and got.dtype == np.float32
            assert np.abs(got - ref).max() <= 1e-4 * ref.max(), (sc.name, late)

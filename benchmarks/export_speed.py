"""The on-board planning step at batch 1 on one thread: the exported planner in ONNX
Runtime (and as a torch.export program) beside uavrl's eager and fused torch step,
flying test II from its fixed start; plus the exported files' sizes.

    pip install -c constraints.txt -e ".[export]"
    python benchmarks/export_speed.py SOURCE [--routes 5] [--no-write]

SOURCE is a policy as for ``uavrl export`` (e.g. ``policies/sac.pt``). Each number
is the median over ``--routes`` routes of the whole route's wall clock (observe, act,
fly, check the outcome), and that divided by its steps.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _report import publish

from uavrl.evaluation.evaluate import EvaluationRequest, planning_time
from uavrl.learning.policies import load_policy
from uavrl.reporting.export import export
from uavrl.world.scenarios import resolve_scenario

SCENARIO = "test_sudden_threat"


class World:
    """Test II at batch 1 as the flight loop's stand-in for the world: arrival and
    collision checked on Python floats. At batch 1 numpy's cost per call (about a
    microsecond) is more than the arithmetic of five circles, and this is the
    benchmark's world, not the env (which checks a batch of UAVs as tensors)."""

    max_steps = 800

    def __init__(self) -> None:
        s = resolve_scenario(SCENARIO)
        self.scenario = s
        self.circles = [(o.center[0], o.center[1], o.radius ** 2, o.appear_at) for o in s.obstacles]
        self.goal = (*s.target.position, s.target.radius ** 2)
        self.size = s.size

    def outcome(self, x: float, y: float, step: int) -> str | None:
        """After ``step``'s move: "success", "crash" or None (fly on)."""
        gx, gy, gr2 = self.goal
        if (x - gx) ** 2 + (y - gy) ** 2 <= gr2:
            return "success"
        if not (0 < x < self.size[0] and 0 < y < self.size[1]) or any(
                (x - cx) ** 2 + (y - cy) ** 2 < r2 for cx, cy, r2, at in self.circles if at <= step + 1):
            return "crash"
        return None


def onnx_route(path: Path, bound: bool):
    """A function that flies one route with ONNX Runtime on one thread (its session made
    once) and returns (seconds, steps, outcome). ``bound=False``: ``sess.run`` with a feed
    of numpy arrays made each step, as docs/deploy.md's example does. ``bound=True``: every
    input and output bound once to a numpy buffer (IOBinding), as a flight loop would run
    it: two bindings take turns, each reading the pose the other wrote, and the range
    used and the active circles are written in place; no array is made per step."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    names = [i.name for i in sess.get_inputs()]
    world = World()
    s = world.scenario
    appear = np.array([o.appear_at for o in s.obstacles])
    shared = {"goal": np.array([s.target.position], np.float32),
              "obstacle_center": np.array([[o.center for o in s.obstacles]], np.float32),
              "obstacle_radius": np.array([[o.radius for o in s.obstacles]], np.float32),
              "obstacle_active": np.zeros((1, len(s.obstacles)), bool), "range_used": np.zeros((1, 1), np.float32)}
    pose = [{"position": np.zeros((1, 2), np.float32), "heading": np.zeros((1, 1), np.float32),
             "prev_action": np.zeros((1, 1), np.float32)} for _ in range(2)]
    outputs = {"action": "prev_action", "next_position": "position", "next_heading": "heading"}
    bindings = []
    for mine, theirs in ((pose[0], pose[1]), (pose[1], pose[0])):
        b = sess.io_binding()
        for name in names:
            b.bind_ortvalue_input(name, ort.OrtValue.ortvalue_from_numpy({**shared, **mine}[name]))
        for out, key in outputs.items():
            buf = theirs[key]
            b.bind_output(out, "cpu", 0, np.float32, list(buf.shape), buf.ctypes.data)
        bindings.append(b)

    def route() -> tuple[float, int, str]:
        pose[0]["position"][:] = s.start.position
        pose[0]["heading"][:] = np.radians(s.start.heading_deg)
        pose[0]["prev_action"][:] = 0.0
        end = "out of range"
        t0 = time.perf_counter()
        if bound:
            for step in range(world.max_steps):
                shared["obstacle_active"][0] = appear <= step
                shared["range_used"][0, 0] = step / world.max_steps
                sess.run_with_iobinding(bindings[step % 2])
                x, y = pose[(step + 1) % 2]["position"][0].tolist()
                if end := world.outcome(x, y, step):
                    break
        else:
            feed = {**shared, **pose[0]}
            for step in range(world.max_steps):
                feed["obstacle_active"] = appear[None] <= step
                feed["range_used"] = np.array([[step / world.max_steps]], np.float32)
                action, feed["position"], feed["heading"] = sess.run(list(outputs), {n: feed[n] for n in names})
                feed["prev_action"] = action
                x, y = feed["position"][0].tolist()
                if end := world.outcome(x, y, step):
                    break
        return time.perf_counter() - t0, step + 1, end or "out of range"

    return route


def export_reference_planner(actor, recipe, path: Path) -> None:
    """The planner in the shared functions' form (``PlannerGraph(lean=False)``), exported
    as ``uavrl export`` exports the lean one, for a side-by-side time."""
    from uavrl.config.recipes import stage_scenario
    from uavrl.reporting import export as ex

    graph = ex.PlannerGraph(ex.PolicyGraph(actor).eval(), recipe, stage_scenario(recipe.curriculum[-1]).size,
                            lean=False).eval()
    args, inputs = ex._example_inputs("planner", graph, 2, ex._largest_paper_obstacles())
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        ex._export_onnx(graph, args, inputs, ["action", "next_position", "next_heading"],
                        {name: {0: batch} for name in inputs}, {}, path)


def session_run_us(paths: dict[str, Path], observe: bool, calls: int = 1000, rounds: int = 7) -> dict[str, float]:
    """Microseconds of one planner ``sess.run`` at batch 1 on one thread (test II's start),
    for each file; the files take turns, ``calls`` each per round, and each keeps its best
    round (the machine is shared: taking turns puts the noise on both alike)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sessions = {name: ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"]) for name, p in paths.items()}
    s = resolve_scenario(SCENARIO)
    feed = {"position": np.array([s.start.position], np.float32),
            "heading": np.array([[np.radians(s.start.heading_deg)]], np.float32),
            "goal": np.array([s.target.position], np.float32),
            "obstacle_center": np.array([[o.center for o in s.obstacles]], np.float32),
            "obstacle_radius": np.array([[o.radius for o in s.obstacles]], np.float32),
            "obstacle_active": np.ones((1, len(s.obstacles)), bool), "range_used": np.zeros((1, 1), np.float32)}
    if observe:
        feed["prev_action"] = np.zeros((1, 1), np.float32)
    calls_of = {}
    for name, sess in sessions.items():
        calls_of[name] = lambda sess=sess: sess.run(None, feed)
        binding = sess.io_binding()  # the inputs and outputs bound once, as fly_onnx_bound runs it
        for i in sess.get_inputs():
            binding.bind_ortvalue_input(i.name, ort.OrtValue.ortvalue_from_numpy(feed[i.name]))
        for o in sess.get_outputs():
            binding.bind_output(o.name, "cpu")
        calls_of[f"{name} bound"] = lambda sess=sess, binding=binding: sess.run_with_iobinding(binding)
    best = dict.fromkeys(calls_of, float("inf"))
    for _ in range(rounds):
        for name, call in calls_of.items():
            for _ in range(50):
                call()
            t0 = time.perf_counter()
            for _ in range(calls):
                call()
            best[name] = min(best[name], (time.perf_counter() - t0) / calls * 1e6)
    return best


def onnx_call_floor(policy: Path, calls: int = 3000) -> tuple[float, float, int, int]:
    """Microseconds of one ``sess.run`` at batch 1, one thread: a one-node graph (Identity,
    ONNX Runtime's own per-call cost) and the exported policy alone; and the node counts."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "identity",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])])
    identity = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], ir_version=10)
    times = []
    for model, name in ((identity.SerializeToString(), "x"), (str(policy), "observation")):
        sess = ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
        shape = [1 if isinstance(d, str) else d for d in sess.get_inputs()[0].shape]
        feed = {name: np.zeros(shape, np.float32)}
        for _ in range(100):
            sess.run(None, feed)
        t0 = time.perf_counter()
        for _ in range(calls):
            sess.run(None, feed)
        times.append((time.perf_counter() - t0) / calls * 1e6)
    nodes = len(onnx.load(str(policy)).graph.node)
    return times[0], times[1], 1, nodes


def pt2_route(path: Path, observe: bool):
    """A function that flies one route with the torch.export program (eager)."""
    module = torch.export.load(path).module()
    world = World()
    s = world.scenario
    center = torch.tensor([[o.center for o in s.obstacles]])
    radius = torch.tensor([[o.radius for o in s.obstacles]])
    appear = torch.tensor([[o.appear_at for o in s.obstacles]])
    goal = torch.tensor([s.target.position])

    def route() -> tuple[float, int, str]:
        pos = torch.tensor([s.start.position])
        heading = torch.tensor([[math.radians(s.start.heading_deg)]])
        prev = torch.zeros(1, 1)
        end = None
        t0 = time.perf_counter()
        with torch.no_grad():
            for step in range(world.max_steps):
                args = [pos, heading, goal, center, radius, appear <= step, torch.tensor([[step / world.max_steps]])]
                prev, pos, heading = module(*args, *([prev] if observe else []))
                x, y = pos[0].tolist()
                if end := world.outcome(x, y, step):
                    break
        return time.perf_counter() - t0, step + 1, end or "out of range"

    return route


def median_routes(fliers: dict[str, object], routes: int) -> dict[str, tuple[float, int, str]]:
    """Each flier's median route (seconds, steps, outcome): one warm-up route each, then
    ``routes`` rounds in which they take turns (noise on a shared machine falls on all)."""
    for fly in fliers.values():
        fly()
    flown = {name: [] for name in fliers}
    for _ in range(routes):
        for name, fly in fliers.items():
            flown[name].append(fly())
    return {name: (statistics.median(r[0] for r in rs), rs[-1][1], rs[-1][2]) for name, rs in flown.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("source")
    ap.add_argument("--routes", type=int, default=5)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    actor, recipe = load_policy(args.source)
    observe = recipe.env.observe_previous_action
    rows, sizes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        files = {}
        for graph in ("policy", "planner"):
            for suffix in (".onnx", ".pt2"):
                path = Path(tmp) / f"{graph}{suffix}"
                t0 = time.perf_counter()
                export(args.source, path, graph=graph)
                files[(graph, suffix)] = path
                sizes.append((graph, suffix, path.stat().st_size, time.perf_counter() - t0))
        files["reference"] = Path(tmp) / "reference.onnx"
        export_reference_planner(actor, recipe, files["reference"])
        fliers = {"exported planner, ONNX Runtime 1 thread, inputs and outputs bound (IOBinding)":
                  onnx_route(files[("planner", ".onnx")], bound=True),
                  "exported planner, ONNX Runtime 1 thread, `sess.run` with a feed per step (docs/deploy.md)":
                  onnx_route(files[("planner", ".onnx")], bound=False),
                  "exported planner in the shared functions' form, ONNX Runtime 1 thread, IOBinding":
                  onnx_route(files["reference"], bound=True),
                  "exported planner, torch.export program (eager)": pt2_route(files[("planner", ".pt2")], observe)}
        rows += [(label, *flown) for label, flown in median_routes(fliers, args.routes).items()]
        run_us = session_run_us({"planner": files[("planner", ".onnx")], "reference": files["reference"]}, observe)
        floor_us, policy_us, _, policy_nodes = onnx_call_floor(files[("policy", ".onnx")])
        import onnx

        planner_nodes = len(onnx.load(str(files[("planner", ".onnx")])).graph.node)
        reference_nodes = len(onnx.load(str(files["reference"])).graph.node)
    for label, compile_ in (("uavrl's eager step (WorldKernel)", False), ("uavrl's fused step (torch.compile)", True)):
        r = planning_time(actor, SCENARIO, EvaluationRequest(episodes=args.routes, env=recipe.env), compile=compile_)
        steps = round(r["planning_seconds"] / r["planning_seconds_per_step"]) if r["planning_successes"] else 0
        rows.append((label, r["planning_seconds"], steps, f"{r['planning_successes']}/{args.routes} success"))
    base = next(sec for label, sec, _, _ in rows if label.startswith("uavrl's eager"))
    lines = [
        "## On-board planning step",
        "",
        f"`{args.source}` ({recipe.algorithm.name}, networks {recipe.network.actor}) flying {SCENARIO} from its fixed "
        f"start at batch 1, one thread; median of {args.routes} routes. The paper's M_t is 0.57 s a route.",
        "",
        "| step | seconds per route | µs per step | steps | outcome | vs uavrl eager |",
        "|---|---:|---:|---:|---|---:|",
    ]
    for label, sec, n, end in rows:
        per = sec / n * 1e6 if n else float("nan")
        lines.append(f"| {label} | {sec:.4f} | {per:.1f} | {n} | {end} | {base / sec:.2f}x |")
    lines += ["", f"One planner call alone (the forms taking turns, best of 7 rounds of 1,000 calls): `sess.run` "
              f"{run_us['planner']:.1f} µs, `run_with_iobinding` {run_us['planner bound']:.1f} µs for the planner "
              f"({planner_nodes} nodes); {run_us['reference']:.1f} µs and {run_us['reference bound']:.1f} µs for the "
              f"shared functions' form ({reference_nodes} nodes; {run_us['reference'] / run_us['planner']:.2f}x). "
              f"The planner's own share of a 414-step route (the paper's length) is then "
              f"{414 * run_us['planner bound'] / 1e3:.1f} ms bound, {414 * run_us['planner'] / 1e3:.1f} ms with `sess.run`. "
              "ONNX Runtime's own cost of "
              f"one call at batch 1 on this machine: {floor_us:.1f} µs for a one-node graph, {policy_us:.1f} µs for "
              f"the policy alone ({policy_nodes} nodes). At batch 1 the step is bound by the cost per node, not by "
              "arithmetic; the rest of a route's time per step is the numpy around the call (the outcome checks, and "
              "with `sess.run` the feed made each step)."]
    lines += ["", "| graph | format | file size | export time (s) |", "|---|---|---:|---:|"]
    for graph, suffix, size, t in sizes:
        lines.append(f"| {graph} | {suffix} | {size / 1024:.1f} KiB | {t:.1f} |")
    publish("export-speed", "\n".join(lines), not args.no_write)


if __name__ == "__main__":
    main()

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
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _report import publish

from uavrl.evaluate import load_policy, planning_time
from uavrl.export import export
from uavrl.scenarios import resolve_scenario

SCENARIO = "test_sudden_threat"


def fly_onnx(path: Path, routes: int) -> tuple[list[float], int, str]:
    """Seconds per route and the route's steps, ONNX Runtime on one thread, numpy around it."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    inputs = [i.name for i in sess.get_inputs()]
    return _fly(lambda feed: sess.run(["action", "next_position", "next_heading"], feed),
                "prev_action" in inputs, routes, np.asarray)


def export_reference_planner(actor, recipe, path: Path) -> None:
    """The planner in the shared functions' form (``PlannerGraph(lean=False)``), exported
    as ``uavrl export`` exports the lean one, for a side-by-side time."""
    from uavrl import export as ex
    from uavrl.recipes import stage_scenario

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
    best = dict.fromkeys(sessions, float("inf"))
    for _ in range(rounds):
        for name, sess in sessions.items():
            for _ in range(50):
                sess.run(None, feed)
            t0 = time.perf_counter()
            for _ in range(calls):
                sess.run(None, feed)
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


def fly_pt2(path: Path, routes: int, observe: bool) -> tuple[list[float], int, str]:
    module = torch.export.load(path).module()

    def run(feed):
        with torch.no_grad():
            return module(*feed.values())

    return _fly(run, observe, routes, torch.from_numpy)


def _fly(run, observe: bool, routes: int, to) -> tuple[list[float], int, str]:
    s = resolve_scenario(SCENARIO)
    max_steps = 800
    center = np.array([[o.center for o in s.obstacles]], np.float32)
    radius = np.array([[o.radius for o in s.obstacles]], np.float32)
    appear = np.array([[o.appear_at for o in s.obstacles]])
    goal = np.array([s.target.position], np.float32)
    seconds, steps, end = [], 0, "out of range"
    for _ in range(routes):
        pos = np.array([s.start.position], np.float32)
        heading = np.array([[np.radians(s.start.heading_deg)]], np.float32)
        prev = np.zeros((1, 1), np.float32)
        t0 = time.perf_counter()
        for step in range(max_steps):
            feed = {"position": pos, "heading": heading, "goal": goal, "obstacle_center": center,
                    "obstacle_radius": radius, "obstacle_active": appear <= step,
                    "range_used": np.array([[step / max_steps]], np.float32)}
            if observe:
                feed["prev_action"] = prev
            feed = {key: to(v) for key, v in feed.items()}
            prev, pos, heading = (np.asarray(x) for x in run(feed))
            x, y = pos[0]
            if np.hypot(x - goal[0, 0], y - goal[0, 1]) <= s.target.radius:
                end = "success"
                break
            live = appear[0] <= step + 1
            if (np.hypot(x - center[0, :, 0], y - center[0, :, 1]) < radius[0])[live].any() or not (
                    0 < x < s.size[0] and 0 < y < s.size[1]):
                end = "crash"
                break
        seconds.append(time.perf_counter() - t0)
        steps = step + 1
    return seconds, steps, end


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
        flown = {key: ([], 0, "") for key in (("planner", ".onnx"), "reference")}
        for _ in range(args.routes):  # route by route, the two forms taking turns
            for key, (secs, _, _) in flown.items():
                sec, n, end = fly_onnx(files[key], 1)
                secs += sec
                flown[key] = (secs, n, end)
        for key, label in ((("planner", ".onnx"), "exported planner, ONNX Runtime 1 thread"),
                           ("reference", "exported planner in the shared functions' form, ONNX Runtime 1 thread")):
            secs, n, end = flown[key]
            rows.append((label, statistics.median(secs), n, end))
        run_us = session_run_us({"planner": files[("planner", ".onnx")], "reference": files["reference"]}, observe)
        secs, n, end = fly_pt2(files[("planner", ".pt2")], args.routes, observe)
        rows.append(("exported planner, torch.export program (eager)", statistics.median(secs), n, end))
        floor_us, policy_us, _, policy_nodes = onnx_call_floor(files[("policy", ".onnx")])
        import onnx

        planner_nodes = len(onnx.load(str(files[("planner", ".onnx")])).graph.node)
        reference_nodes = len(onnx.load(str(files["reference"])).graph.node)
    for label, compile_ in (("uavrl's eager step (WorldKernel)", False), ("uavrl's fused step (torch.compile)", True)):
        r = planning_time(actor, SCENARIO, recipe.env, trajectories=args.routes, compile=compile_)
        steps = round(r["planning_seconds"] / r["planning_seconds_per_step"]) if r["planning_successes"] else 0
        rows.append((label, r["planning_seconds"], steps, f"{r['planning_successes']}/{args.routes} success"))
    base = rows[3][1]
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
    lines += ["", f"`sess.run` alone (the two forms taking turns, best of 7 rounds of 1,000 calls): {run_us['planner']:.1f} µs for the planner "
              f"({planner_nodes} nodes), {run_us['reference']:.1f} µs for the shared functions' form "
              f"({reference_nodes} nodes; {run_us['reference'] / run_us['planner']:.2f}x). ONNX Runtime's own cost of "
              f"one call at batch 1 on this machine: {floor_us:.1f} µs for a one-node graph, {policy_us:.1f} µs for "
              f"the policy alone ({policy_nodes} nodes). At batch 1 the step is bound by the cost per node, not by "
              "arithmetic; the rest of a route's time per step is the numpy around the call."]
    lines += ["", "| graph | format | file size | export time (s) |", "|---|---|---:|---:|"]
    for graph, suffix, size, t in sizes:
        lines.append(f"| {graph} | {suffix} | {size / 1024:.1f} KiB | {t:.1f} |")
    publish("export-speed", "\n".join(lines), not args.no_write)


if __name__ == "__main__":
    main()

"""``env.route_preview``: the angle to the point some way down the geodesic field.

Hand-computed angles on open maps and round a circle, the goal, batch independence,
the env against the kernel, the recipe's errors and the field-pursuit yardstick."""

import math

import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs, step_mdp

from uavrl.config.recipes import RecipeError, load_recipe
from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy, planning_time
from uavrl.learning.algos import make_algorithm
from uavrl.pilots.planners import FieldPursuit
from uavrl.world.geodesic import GeodesicFields, field_descent, route_preview, tangent_field
from uavrl.world.kernel import WorldKernel
from uavrl.world.stack import apf_transforms, make_env

SIZE = (300.0, 300.0)


def _field(goal, circles=(), margin=5.0):
    c = torch.tensor([[list(x[:2]) for x in circles]] if circles else [[[0.0, 0.0]]])
    r = torch.tensor([[x[2] for x in circles]] if circles else [[1.0]])
    a = torch.ones_like(r, dtype=torch.bool) if circles else torch.zeros(1, 1, dtype=torch.bool)
    return tangent_field(torch.tensor([goal]), c, r, a, SIZE, margin=margin)


def _angle_deg(sin_cos):
    return math.degrees(math.atan2(float(sin_cos[0, 0]), float(sin_cos[0, 1])))


@settings(max_examples=40, deadline=None)
@given(x=st.floats(20, 280), y=st.floats(20, 280), heading=st.floats(-math.pi, math.pi),
       gx=st.floats(20, 280), gy=st.floats(20, 280))
def test_open_map_points_at_the_goal(x, y, heading, gx, gy):
    """With no circle the field is the straight-line distance: the preview is the
    bearing of the goal from the heading (left positive), to a degree."""
    if math.hypot(gx - x, gy - y) < 30:
        return
    field = _field((gx, gy))
    pv = route_preview(field, torch.tensor([[x, y]]), torch.tensor([[heading]]), SIZE, 24.0)
    bearing = math.degrees(math.atan2(gy - y, gx - x) - heading)
    bearing = (bearing + 180) % 360 - 180
    assert abs(((_angle_deg(pv) - bearing) + 180) % 360 - 180) < 1.0
    assert abs(float(pv.square().sum()) - 1.0) < 1e-5


def test_round_a_circle_it_points_along_the_tangent():
    """2 below the line through a circle of radius 20 (grown by its margin of 5 to 25)
    whose centre is 100 ahead, the shortest route runs along the lower tangent: the
    preview, 24 on, lies on it, at atan(2/100) - asin(25/100) = -13.33 deg from east."""
    field = _field((250.0, 150.0), [(150.0, 150.0, 20.0)])
    pv = route_preview(field, torch.tensor([[50.0, 148.0]]), torch.tensor([[0.0]]), SIZE, 24.0)
    expected = math.degrees(math.atan2(2.0, 100.0) - math.asin(25.0 / 100.0))
    assert abs(_angle_deg(pv) - expected) < 1.0
    # The point itself is 24 on along that tangent, clear of the grown circle.
    p = field_descent(field, torch.tensor([[50.0, 148.0]]), SIZE, 24.0)
    assert abs(float((p - torch.tensor([50.0, 148.0])).norm()) - 24.0) < 0.5
    assert float((p - torch.tensor([150.0, 150.0])).norm()) > 25.0


def test_at_the_goal_it_says_straight_on():
    field = _field((150.0, 150.0))
    pv = route_preview(field, torch.tensor([[150.5, 150.0]]), torch.tensor([[1.0]]), SIZE, 24.0)
    assert pv.tolist() == [[0.0, 1.0]]


def test_rows_index_the_distinct_maps():
    """Fields of the distinct maps with each row's index give what each row's own field gives."""
    fields = torch.cat((_field((250.0, 250.0)), _field((40.0, 260.0), [(120.0, 200.0, 30.0)])))
    rows = torch.tensor([1, 0, 1, 1])
    pos = torch.tensor([[30.0, 30.0], [100.0, 50.0], [200.0, 100.0], [60.0, 150.0]])
    heading = torch.tensor([[0.3], [-2.0], [2.5], [1.2]])
    batched = route_preview(fields, pos, heading, SIZE, 24.0, rows)
    for i in range(4):
        alone = route_preview(fields[rows[i]].unsqueeze(0), pos[i:i + 1], heading[i:i + 1], SIZE, 24.0)
        assert torch.allclose(batched[i:i + 1], alone, atol=1e-6)


def test_env_observes_it_last_and_the_kernel_agrees():
    """Two more numbers after the previous action, in the spec's bounds; the planning
    kernel's observation equals the env's along jittered flights past test II's threat,
    and M_t runs with it."""
    env = make_env("test_sudden_threat", batch_size=[6], seed=0, attraction="geodesic", observe_previous_action=True,
                   route_preview=24.0)
    check_env_specs(env)
    spec = env.observation_spec["observation"]
    assert spec.shape[-1] == 36 and spec.space.low[0, -2:].tolist() == [-1.0, -1.0]
    kernel = WorldKernel(env.base_env, observe_previous_action=True, geodesic=GeodesicFields(env.base_env.size),
                         route_preview=24.0)
    td = env.reset()
    s = kernel.state_from(td)
    gen = torch.Generator().manual_seed(0)
    for t in range(250):  # past step 210, when test II's threat appears
        obs = kernel.observation(s)
        assert torch.allclose(obs, td["observation"], atol=1e-5), t
        # half the preview's angle, jittered: flights that get round the circles
        a = FieldPursuitActor()(obs) + torch.rand(6, 1, generator=gen) * 0.1 - 0.05
        td["action"] = a
        td = env.step(td)
        s, _, _ = kernel.step(s, a)
        if td["next", "done"].any():
            break
        td = step_mdp(td)
    assert t > 200
    r = load_recipe("recipes/quick.yaml", ["env.attraction=geodesic", "env.observe_previous_action=true",
                                           "env.route_preview=24", "network.actor=[16]", "network.critic=[16]"])
    actor = make_algorithm(r, env.action_spec_unbatched, "cpu").actor  # 36 inputs
    m = planning_time(actor, "test_sudden_threat", EvaluationRequest(episodes=1, env=r.env))
    assert m["planning_trajectories"] == 1 and math.isfinite(m["planning_seconds_per_step"])


class FieldPursuitActor(torch.nn.Module):
    """Half the preview's angle, from the observation, as FieldPursuit turns."""

    def forward(self, obs):
        return (0.5 * torch.atan2(obs[..., -2:-1], obs[..., -1:]) / math.radians(15)).clamp(-1, 1)


def test_field_pursuit_flies_both_test_maps():
    """The yardstick: turning by half the angle to the point 24 down the field flies
    both test maps, round test II's threat, and smoothly."""
    for sc in ("test_unfamiliar", "test_sudden_threat"):
        m = evaluate_policy(FieldPursuit(GeodesicFields(SIZE)), sc, EvaluationRequest(episodes=8, mode="deterministic",
                            jitter_radius=5, jitter_heading_deg=10))
        assert m["success_rate"] == 1.0 and m["smoothness"] < 16 and m["length"] < 402


def test_needs_the_geodesic_field_and_a_distance():
    with pytest.raises(ValueError, match="route_preview.*attraction='geodesic'"):
        apf_transforms(SIZE, route_preview=24.0)
    with pytest.raises(ValueError, match="route_preview: expected a distance >= 0"):
        apf_transforms(SIZE, route_preview=-1.0, attraction="geodesic")
    with pytest.raises(RecipeError, match="env.route_preview: expected 0 unless attraction is 'geodesic'"):
        load_recipe("recipes/quick.yaml", ["env.route_preview=24"])
    with pytest.raises(RecipeError, match=r"env.route_preview: expected a distance in \[0, 100\]"):
        load_recipe("recipes/quick.yaml", ["env.attraction=geodesic", "env.route_preview=200"])
    r = load_recipe("recipes/quick.yaml", ["env.attraction=geodesic", "env.route_preview=24"])
    assert r.env.observation_size == 35


def test_gymnasium_view_takes_the_bounds_of_the_env():
    import gymnasium

    import uavrl  # noqa: F401 - registers the env

    env = gymnasium.make("uavrl/RoutePlanning-v0", scenario="test_unfamiliar", attraction="geodesic",
                         observe_previous_action=True, route_preview=24.0)
    space = env.observation_space
    assert space.shape == (36,) and space.low[33:].tolist() == [-1.0, -1.0, -1.0]
    assert space.low[4:].min() == -1.0 and space.low[4:33].tolist() == [0.0] * 29
    obs, _ = env.reset(seed=0)
    assert space.contains(obs)


def test_cli_evaluates_field_pursuit(tmp_path, capsys):
    import json

    from uavrl.cli import main

    out = tmp_path / "rows.json"
    assert main(["evaluate", "--planner", "field-pursuit", "--pursuit-distance", "30", "--episodes", "5",
                 "--scenario", "test_unfamiliar", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())
    assert row["policy"] == "field pursuit 30 (geodesic field)" and row["success_rate"] == 1.0
    assert row["input_class"] == "map-wide"
    assert main(["evaluate", "--planner", "field-pursuit", "--pursuit-distance", "0"]) == 2
    assert "--pursuit-distance: expected a distance > 0, got 0" in capsys.readouterr().err


def test_preview_teacher_labels_each_state_with_field_pursuit_s_action():
    """``algorithm.guidance.teacher: preview``: the label of every state, read off its
    observation alone, is the action field pursuit takes there (distance and gain the
    same), along flights past test II's threat; a batch of any shape is labelled."""
    from uavrl.config.recipes import GuidanceSection
    from uavrl.learning.algos.base import EXPERT_ACTION_KEY
    from uavrl.learning.guidance import PreviewLabels

    env = make_env("test_sudden_threat", batch_size=[2], seed=1, attraction="geodesic", observe_previous_action=True,
                   route_preview=24.0)
    flights = env.rollout(240, FieldPursuit(GeodesicFields(SIZE), distance=24.0, gain=0.5), break_when_any_done=False)
    labels = PreviewLabels(GuidanceSection(weight=1.0, teacher="preview", gain=0.5), 15.0)(flights.clone())
    assert labels[EXPERT_ACTION_KEY].shape == (2, 240, 1)
    assert torch.allclose(labels[EXPERT_ACTION_KEY], flights["action"], atol=1e-5)
    assert float(flights["action"].abs().max()) > 0.3  # it turned: the labels are not all 0
    at_gain_1 = PreviewLabels(GuidanceSection(weight=1.0, teacher="preview", gain=1.0), 15.0)
    assert torch.allclose(at_gain_1.actions(flights["observation"]), (2 * flights["action"]).clamp(-1, 1), atol=1e-5)


def test_preview_teacher_needs_the_preview():
    base = ["env.attraction=geodesic", "algorithm.guidance={weight: 1.0, teacher: preview}"]
    with pytest.raises(RecipeError, match="algorithm.guidance.teacher: expected 'pilot' unless env.route_preview > 0"):
        load_recipe("recipes/quick.yaml", base)
    with pytest.raises(RecipeError, match="algorithm.guidance.teacher: expected one of 'pilot', 'preview'"):
        load_recipe("recipes/quick.yaml", ["algorithm.guidance.teacher=oracle"])
    from uavrl.learning.guidance import PilotLabels, PreviewLabels
    from uavrl.learning.learners import guidance_labels

    r = load_recipe("recipes/quick.yaml", [*base, "env.route_preview=24"])
    assert isinstance(guidance_labels(r), PreviewLabels)  # what training labels its batches with
    assert isinstance(guidance_labels(load_recipe("recipes/best-sac.yaml", ["algorithm.guidance.teacher=pilot"])),
                      PilotLabels)


def test_training_stores_field_pursuit_s_label_with_every_transition(tmp_path):
    """A real (short) SAC run with 3-step targets: every transition in its replay buffer
    carries, as its label, field pursuit's action at its own observation, which the
    pilot's labels (a route over the whole map) would not be."""
    from uavrl.config.recipes import GuidanceSection
    from uavrl.learning.algos.base import EXPERT_ACTION_KEY
    from uavrl.learning.guidance import PreviewLabels
    from uavrl.learning.train import train
    from uavrl.records.checkpoint import load_checkpoint

    recipe = load_recipe("recipes/quick.yaml", [
        "curriculum=[{scenario: recipes/maps/random-four.yaml, timesteps: 96}]", "env.num_envs=2",
        "env.attraction=geodesic", "env.route_preview=24", "network.actor=[16]", "network.critic=[16]",
        "algorithm.learning_starts=10000", "algorithm.n_steps=3", "training.progress=false", "tracking.enabled=false",
        "algorithm.guidance={weight: 1.0, teacher: preview, gain: 0.5}", "evaluation.episodes=1",
        "evaluation.scenarios=[test_unfamiliar]", f"training.output_dir={tmp_path}"])
    data = load_checkpoint(next(train(recipe).output_dir.glob("checkpoint.pt")))["buffer"]["_storage"]["_storage"]
    n = int((data["observation"].abs().sum(-1) > 0).sum())
    assert n >= 80  # the stage's transitions, less the 3-step windows held back
    labels, obs = data[EXPERT_ACTION_KEY][:n], data["observation"][:n]
    assert obs.shape[-1] == 35
    teacher = PreviewLabels(GuidanceSection(teacher="preview", gain=0.5), 15.0).actions(obs)
    assert torch.allclose(labels, teacher, atol=1e-6) and float(labels.abs().max()) > 0.05
    assert not torch.allclose(labels, data["action"][:n], atol=1e-3)  # random actions, labelled


@pytest.mark.long
def test_compiled_probes_and_preview_observe_what_the_eager_ones_do():
    """``env.compile_probes`` compiles the geodesic probes and the preview (the memo stays
    eager): on random maps, a map per row with partial resets, the compiled env's
    observations and rewards equal the eager env's."""
    from torch._dynamo.utils import counters

    kw = dict(batch_size=[6], seed=3, attraction="geodesic", observe_previous_action=True, route_preview=24.0,
              world={"max_steps": 50})  # ranges end early: partial resets
    eager = make_env("recipes/maps/random-four.yaml", **kw)
    fused = make_env("recipes/maps/random-four.yaml", compile_probes=True, **kw)
    before = counters["stats"]["unique_graphs"]
    te, tf = eager.reset(), fused.reset()
    gen = torch.Generator().manual_seed(0)
    resets = 0
    for t in range(120):
        torch.testing.assert_close(tf["observation"], te["observation"], rtol=0, atol=1e-4, msg=f"step {t}")
        a = FieldPursuitActor()(te["observation"]) + torch.rand(6, 1, generator=gen) * 0.6 - 0.3
        te["action"], tf["action"] = a, a.clone()
        (oe, te), (of, tf) = eager.step_and_maybe_reset(te), fused.step_and_maybe_reset(tf)
        torch.testing.assert_close(of["next", "reward"], oe["next", "reward"], rtol=0, atol=1e-4)
        assert torch.equal(of["next", "done"], oe["next", "done"])
        resets += int(oe["next", "done"].sum())
    assert resets > 0  # partial resets: new maps for some rows, solved by the eager memo
    assert counters["stats"]["unique_graphs"] > before  # it really compiled


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), batch=st.sampled_from([1, 3, 8, 64]))
@example(seed=7362, batch=1)  # the second map's goal inside a circle: a field of inf
def test_descent_and_lookup_are_the_per_coordinate_lookup_bit_for_bit(seed, batch):
    """field_descent and field_lookup (one bilinear reader, its constants made once, both
    coordinates in one tensor) give, bit for bit, what the per-coordinate lookup the
    study's policies were trained on gives (written out here): rows index a few maps,
    points anywhere on and off the map."""
    from uavrl.world.geodesic import ROUTE_PREVIEW_STEP, field_lookup

    def lookup(field, pos, rows):  # the lookup as it was: u and v apart, the corners made per call
        h, (nx, ny) = 300.0 / 100, field.shape[-2:]
        u = (pos[..., 0] / h).clamp(0.0, nx - 1 - 1e-4)
        v = (pos[..., 1] / h).clamp(0.0, ny - 1 - 1e-4)
        iu, jv = u.floor(), v.floor()
        fu, fv = u - iu, v - jv
        base = rows.unsqueeze(-1) * (nx * ny) + iu.long() * ny + jv.long()
        idx = base.unsqueeze(-1) + torch.tensor((0, 1, ny, ny + 1))
        f = field.reshape(-1)[idx]
        return torch.lerp(torch.lerp(f[..., 0], f[..., 1], fv), torch.lerp(f[..., 2], f[..., 3], fv), fu)

    gen = torch.Generator().manual_seed(seed)
    xy, r = (torch.rand(3, 2, generator=gen) * 200 + 50).tolist(), (torch.rand(3, generator=gen) * 20 + 10).tolist()
    circles = [(x, y, ri) for (x, y), ri in zip(xy, r, strict=True)]
    fields = torch.cat([_field((250.0, 260.0), circles[:1]), _field((40.0, 200.0), circles), _field((150.0, 150.0))])
    pos = torch.rand(batch, 2, generator=gen) * 340 - 20
    rows = torch.randint(0, 3, (batch,), generator=gen)
    d = 0.5 * 300.0 / 100
    probe = torch.tensor([[d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d], [0.0, 0.0]])
    p = pos
    for _ in range(12):
        v = lookup(fields, p.unsqueeze(1) + probe, rows)
        g = torch.stack((v[:, 0] - v[:, 1], v[:, 2] - v[:, 3]), -1)
        move = g * (-ROUTE_PREVIEW_STEP / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp_min(1e-9))
        p = torch.where(v[:, 4:5] < ROUTE_PREVIEW_STEP, p, p + move)
    # Bit for bit (tolerance 0); NaN where both give it: a goal drawn inside a circle has
    # no route, every cell of its field is inf, and both descents read inf - inf there.
    def same(a, b):
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)

    same(field_descent(fields, pos, SIZE, 24.0, rows=rows), p)
    same(field_descent(fields[rows], pos, SIZE, 24.0), p)
    points = torch.rand(batch, 7, 2, generator=gen) * 340 - 20
    same(field_lookup(fields, points, SIZE, 100, rows), lookup(fields, points, rows))
    same(field_lookup(fields, pos, SIZE, 100, rows), lookup(fields, pos.unsqueeze(1), rows))


def test_planning_time_reports_the_field_solves_share(monkeypatch):
    """M_t at batch 1 of a policy that pursues the preview: it succeeds on test II, its
    time solving the geodesic field (at the start and when the threat appears) is a
    positive part of M_t; on the paper's field nothing is solved."""
    import uavrl.evaluation.evaluate

    pursue = FieldPursuitActor()
    monkeypatch.setattr(uavrl.evaluation.evaluate, "deterministic_action_fn", lambda _actor: pursue)
    r = load_recipe("recipes/quick.yaml", ["env.attraction=geodesic", "env.observe_previous_action=true",
                                           "env.route_preview=24"])
    m = planning_time(None, "test_sudden_threat", EvaluationRequest(episodes=1, env=r.env))
    assert m["planning_successes"] == 1
    assert 0 < m["planning_field_seconds"] < m["planning_seconds"]
    paper = planning_time(None, "test_unfamiliar", EvaluationRequest(episodes=1, env=load_recipe("recipes/quick.yaml").env))
    assert paper["planning_field_seconds"] == 0.0

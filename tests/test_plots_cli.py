"""``uavrl plot scenario`` and the plotting function."""

import subprocess
import sys

import matplotlib.image as mpimg
import numpy as np

from uavrl.cli import main
from uavrl.evaluation.plots import plot_scenario, potential_grid, save_figure
from uavrl.world.scenarios import get_scenario


def test_cli_writes_png(tmp_path, capsys):
    out = tmp_path / "fig" / "threat.png"
    assert main(["plot", "scenario", "test_sudden_threat", "--out", str(out)]) == 0
    img = mpimg.imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 300
    assert img[..., :3].std() > 0.1  # a picture, not a blank page
    assert not list(out.parent.glob(".*.tmp"))


def test_cli_bad_scenario_exits_2(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "uavrl.cli", "plot", "scenario", "nowhere", "--out", str(tmp_path / "x.png")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "unknown name 'nowhere'" in r.stderr
    assert not (tmp_path / "x.png").exists()


def test_plot_takes_routes(tmp_path):
    route = np.stack([np.linspace(10, 280, 50), np.linspace(10, 280, 50)], -1)
    fig = plot_scenario("test_unfamiliar", routes={"SAC": route})
    assert [line.get_label() for line in fig.axes[0].get_lines()][-1] == "SAC"
    save_figure(fig, tmp_path / "r.png")


def test_potential_grid_matches_field():
    xs, ys, u = potential_grid(get_scenario("test_unfamiliar"), (280.0, 280.0), resolution=10.0)
    assert u.shape == (30, 30)
    # Far from walls and obstacles the field is the attractive cone: U = |q - g|.
    i, j = int(np.argmin(abs(ys - 255))), int(np.argmin(abs(xs - 35)))
    assert abs(u[i, j] - np.hypot(xs[j] - 280, ys[i] - 280)) < 1e-9


def test_potential_grid_on_the_geodesic_field(tmp_path):
    """With attraction="geodesic" the drawn field is the env's: the same in sight of the
    goal, higher behind a circle (the route round it is longer than the straight line)."""
    sc = get_scenario("test_unfamiliar")
    xs, ys, paper = potential_grid(sc, (280.0, 280.0), resolution=10.0)
    _, _, geo = potential_grid(sc, (280.0, 280.0), resolution=10.0, attraction="geodesic")
    i, j = int(np.argmin(abs(ys - 255))), int(np.argmin(abs(xs - 255)))  # beside the goal
    assert abs(geo[i, j] - paper[i, j]) < 0.1
    i, j = int(np.argmin(abs(ys - 35))), int(np.argmin(abs(xs - 35)))  # behind (80, 80) from the goal
    assert geo[i, j] > paper[i, j] + 5.0
    assert main(["plot", "scenario", "test_unfamiliar", "--attraction", "geodesic", "--out", str(tmp_path / "f.png")]) == 0
    assert (tmp_path / "f.png").stat().st_size > 10_000


def test_plot_route_flies_the_policy_and_draws_the_shortest_path(tmp_path, monkeypatch, capsys):
    import torch

    import uavrl.cli
    import uavrl.evaluation.plots
    from uavrl import make_env
    from uavrl.config.recipes import load_recipe, recipe_to_dict
    from uavrl.learning.algos import make_algorithm
    from uavrl.records.checkpoint import save_checkpoint

    recipe = load_recipe("recipes/quick.yaml", ["network.actor=[16]", "network.critic=[16]"])
    torch.manual_seed(0)
    algo = make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")
    src = tmp_path / "sac.pt"
    save_checkpoint({"recipe": recipe_to_dict(recipe), "actor": algo.actor.state_dict(), "algorithm": "sac_v2"}, src)
    drawn = {}
    real_save = uavrl.evaluation.plots.save_figure
    monkeypatch.setattr(uavrl.cli, "save_figure", lambda fig, path: drawn.setdefault("fig", fig) and real_save(fig, path))
    out = tmp_path / "route.png"
    assert main(["plot", "route", str(src), "--out", str(out), "--episodes", "2", "--jitter-radius", "5"]) == 0
    assert "wrote" in capsys.readouterr().out and out.is_file()
    labels = [line.get_label() for line in drawn["fig"].axes[0].get_lines()]
    policy = [name for name in labels if name.startswith("sac_v2 ")]
    assert len(policy) == 2 and all("Σ|a|" in name and "length" in name for name in policy)
    assert any(name.startswith("shortest collision-free path (395.0") for name in labels)
    # Many routes: one legend line per outcome with its count, not one per route.
    drawn.clear()
    assert main(["plot", "route", str(src), "--out", str(out), "--episodes", "12", "--mode", "stochastic"]) == 0
    legend = [t.get_text() for t in drawn["fig"].axes[0].get_legend().get_texts()]
    grouped = [t for t in legend if t.startswith("sac_v2: ")]
    assert grouped and sum(int(t.split(" of 12")[0].rsplit(" ", 1)[1]) for t in grouped) == 12
    assert all("mean Σ|a|" in t for t in grouped) and len(legend) <= 5
    assert main(["plot", "route", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x.png")]) == 2
    assert main(["plot", "route", str(src), "--scenario", "nowhere", "--out", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()

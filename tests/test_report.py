"""The report's figure of failed unseen maps, on hand-made study data (no MLflow)."""

from uavrl.evaluation.generalisation import generalisation_maps
from uavrl.reporting.report import _write_failed_maps


def _gen_rows(names, failed_on=()):
    route = [[10.0, 10.0], [40.0, 45.0], [70.0, 80.0]]
    return [{"map": n, "success_rate": 0.5 if n in failed_on else 1.0,
             "failed_routes": [route] if n in failed_on else []} for n in names]


def test_the_apf_planners_failed_maps_are_drawn_and_a_stale_figure_goes(tmp_path):
    names = [s.name for s in generalisation_maps(3)]
    ok = {"label": "SAC", "generalisation": _gen_rows(names)}
    data = {"name": "t", "children": [ok], "yardstick_generalisation": {"APF planner": [_gen_rows(names, failed_on=[names[1]])]}}
    path = _write_failed_maps(data, tmp_path)
    # Every learned policy solved every map; the APF planner failed one, so the figure is there.
    assert path == tmp_path / "generalisation_failures.png" and path.stat().st_size > 5_000

    data["yardstick_generalisation"] = {"APF planner": [_gen_rows(names)]}  # now nothing fails anywhere
    assert _write_failed_maps(data, tmp_path) is None
    assert not path.exists()  # the earlier report's figure would show failures that are gone


def test_a_policys_failure_is_drawn_without_a_yardstick(tmp_path):
    names = [s.name for s in generalisation_maps(2)]
    data = {"name": "t", "children": [{"label": "TD3", "generalisation": _gen_rows(names, failed_on=[names[0]])}]}
    assert _write_failed_maps(data, tmp_path).stat().st_size > 5_000

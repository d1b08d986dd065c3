"""The study's report, rebuilt from MLflow alone: the paper's Tables 2 and 3 with the mean
and 95% confidence interval over seeds (Markdown and CSV), the training curves of
Figures 10-11 (band over seeds), and the routes of Figures 12-13."""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
import tempfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from uavrl.config.provenance import INPUT_CLASS_TAG, LOCAL, input_class, provenance
from uavrl.config.recipes import recipe_from_mapping
from uavrl.evaluation.evaluate import SCORING_REWARD
from uavrl.evaluation.generalisation import generalisation_maps, generalisation_summary
from uavrl.evaluation.plots import mark_emergent, plot_scenario, save_figure
from uavrl.learning.nets import actor_config
from uavrl.learning.policies import load_policy
from uavrl.learning.train import TIMED, TRAIN_SECONDS_TAG
from uavrl.records.checkpoint import load_checkpoint, save_checkpoint
from uavrl.records.run_checkpoints import MODEL_ARTIFACT, find_model
from uavrl.records.tracking import default_tracking_uri

__all__ = ["ci95", "find_study", "collect_study", "build_report", "median_child", "ship_policies"]

# Two-sided 95% Student t quantiles by degrees of freedom.
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
        12: 2.179, 15: 2.131, 20: 2.086, 25: 2.060, 30: 2.042}

METRICS = [
    ("success_rate", "M_s", "{:.1%}"),
    ("return", "M_r", "{:.2f}"),
    ("smoothness", "M_a", "{:.2f}"),
    ("smoothness_deg", "M_a (deg)", "{:.1f}"),
    ("length", "M_l", "{:.1f}"),
    ("length_gap", "gap to shortest", "{:+.1%}"),
    ("planning_seconds", "M_t batch 1 (s)", "{:.4f}"),
    ("seconds_per_trajectory_batched", "M_t batched (s)", "{:.5f}"),
    ("crash_rate", "crash", "{:.1%}"),
    ("range_exceeded_rate", "range exceeded", "{:.1%}"),
]


def ci95(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% confidence interval (Student t); NaNs are left out."""
    v = [x for x in values if x is not None and not math.isnan(x)]
    if not v:
        return math.nan, math.nan
    if len(v) == 1:
        return v[0], math.nan
    df = len(v) - 1
    t = _T95.get(df) or next((_T95[k] for k in sorted(_T95) if k >= df), 1.96)
    return statistics.mean(v), t * statistics.stdev(v) / math.sqrt(len(v))


def find_study(study: str, client, experiment: str = "uavrl-studies"):
    """The parent run: by run id, or the latest study of that name."""

    try:
        return client.get_run(study)
    except MlflowException:
        pass
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise LookupError(f"no MLflow experiment {experiment!r}")
    runs = client.search_runs([exp.experiment_id], filter_string=f"tags.`uavrl.study` = '{study}'",
                              order_by=["attributes.start_time DESC"], max_results=1)
    if not runs:
        raise LookupError(f"no study run named {study!r} in experiment {experiment!r}")
    return runs[0]


def download_json(client, run_id: str, path: str) -> Any:
    with tempfile.TemporaryDirectory() as tmp:
        local = client.download_artifacts(run_id, path, tmp)
        return json.loads(Path(local).read_text())


def collect_study(client, parent) -> dict[str, Any]:
    """Children (label, seed, evaluation rows, training curves) and yardsticks of a study run."""
    exp_id = parent.info.experiment_id
    children = client.search_runs([exp_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'",
                                  max_results=10_000)
    out = []
    for c in children:
        if c.data.tags.get("uavrl.evaluated") != "1":
            continue
        hist = {k: [(m.step, m.value) for m in client.get_metric_history(c.info.run_id, k)]
                for k in ("train/return_ma50", "train/success_rate_ma50", "train/stage")}
        rows = download_json(client, c.info.run_id, "evaluation.json")
        out.append({
            "run_id": c.info.run_id,
            "label": c.data.tags.get("study_label", c.data.tags.get("algorithm", "?")),
            "input_class": c.data.tags.get(INPUT_CLASS_TAG) or _class_of_params(c.data.params),
            "validation": _optional_json(client, c.info.run_id, "validation.json"),
            "seed": int(c.data.tags.get("seed", 0)),
            "commit": c.data.tags.get("git_commit", ""),
            "rows": rows,
            "generalisation": _optional_json(client, c.info.run_id, "generalisation.json"),
            "history": hist,
            **_train_minutes(client, c),
        })
    yard = _optional_json(client, parent.info.run_id, "yardsticks.json") or []
    all_local = all(c["input_class"] == "local" for c in out)
    legacy = False
    for c in out:  # M_r of rows evaluated before it was scored apart: the env's own reward
        for r in c["rows"]:
            legacy |= _legacy_return(r, c["input_class"] == "local")
    for r in yard:  # a study's planners before they were named: the APF planner alone
        legacy |= _legacy_return(r, all_local)
        r.setdefault("policy", "APF planner (paper's field)")
        r.setdefault("input_class", "local")
    yard_gen = _optional_json(client, parent.info.run_id, "yardstick_generalisation.json")
    if isinstance(yard_gen, list):  # the APF planner alone, one seed
        yard_gen = {"APF planner (paper's field)": [yard_gen]}
    out.sort(key=lambda c: (c["label"], c["seed"]))
    tags = parent.data.tags
    return {"children": out, "yardsticks": yard, "yardstick_generalisation": yard_gen or {},
            "yardstick_validation": _optional_json(client, parent.info.run_id, "yardstick_validation.json") or [],
            "selection": tags.get("uavrl.selection", ""),
            "legacy_return": legacy,
            "selection_on_test_maps": tags.get("uavrl.selection_on_test_maps") == "1",
            "name": tags.get("uavrl.study", parent.info.run_name)}


def _legacy_return(row: dict[str, Any], paper_field: bool) -> bool:
    """A row evaluated before M_r was scored with the paper's reward (it has no
    ``input_class``) scored it with its env's reward: that is the paper's where the env
    flew the paper's field (``paper_field``), else not comparable, so left out (NaN)."""
    if "input_class" not in row and not paper_field:
        row["return"] = math.nan
        return True
    return False


def _class_of_params(params: dict[str, str]) -> str:
    """A run's input class from its recipe params (a run logged before the tag existed)."""

    return input_class(SimpleNamespace(attraction=params.get("env.attraction", "paper"),
                                       route_preview=float(params.get("env.route_preview", 0) or 0)))


def _train_minutes(client, run) -> dict[str, Any]:
    """A child's minutes of training: its tag ``uavrl.train_seconds`` (the whole wall clock
    of its training, resumes summed), or for a run trained before that tag existed a lower
    bound, the sum of its ``time/*`` sections (collect, update, ... at every logged point;
    setup, untimed work between sections and what follows the last point are not in them);
    ``train_minutes_from`` says which."""

    if TRAIN_SECONDS_TAG in run.data.tags:
        return {"train_minutes": float(run.data.tags[TRAIN_SECONDS_TAG]) / 60, "train_minutes_from": "clock"}
    spent = sum(m.value for name in TIMED for m in client.get_metric_history(run.info.run_id, f"time/{name}"))
    return {"train_minutes": spent / 60 if spent else math.nan, "train_minutes_from": "sections"}


def _optional_json(client, run_id: str, path: str) -> Any:
    """A JSON artifact, or None where the run has none (a study without that part)."""
    names = {a.path for a in client.list_artifacts(run_id)}
    return download_json(client, run_id, path) if path in names else None


GENERALISATION_METRICS = [
    ("success_rate", "success", "{:.1%}"),
    ("maps_always_solved", "maps solved in every episode", "{:.1f}"),
    ("maps_never_solved", "maps never solved", "{:.1f}"),
    ("length_gap", "length gap to each map's shortest", "{:+.1%}"),
    ("smoothness", "M_a", "{:.2f}"),
]


def _generalisation_table(data: dict[str, Any]) -> tuple[str, list[dict[str, Any]]]:
    """Success, maps solved, length gap and M_a on the unseen maps, mean ± CI over seeds."""

    by_algo: dict[str, list[dict[str, float]]] = {}
    classes: dict[str, str] = {}
    for c in data["children"]:
        if c.get("generalisation"):
            by_algo.setdefault(c["label"], []).append(generalisation_summary(c["generalisation"]))
            classes[c["label"]] = c["input_class"]
    for label, per_seed in (data.get("yardstick_generalisation") or {}).items():
        by_algo[label] = [generalisation_summary(g) for g in per_seed]
        classes[label] = _yardstick_class(data, label)
    if not by_algo:
        return "", []
    first = next(c["generalisation"] for c in data["children"] if c.get("generalisation"))
    md = [f"### Generalisation: {len(first)} unseen random maps (uavrl.evaluation.generalisation), "
          f"{first[0]['episodes']} episodes each, deterministic with the start jitter", "",
          "Planners fly each seed's episodes (its starts on every map).", "",
          "| policy | inputs | seeds | " + " | ".join(h for _, h, _ in GENERALISATION_METRICS) + " |",
          "|---|---|---:|" + "---:|" * len(GENERALISATION_METRICS)]
    csv_rows = []
    for algo, sums in by_algo.items():
        rec: dict[str, Any] = {"scenario": "generalisation", "mode": "jitter", "algorithm": algo,
                               "input_class": classes[algo], "seeds": len(sums)}
        cells = []
        for key, _, fmt in GENERALISATION_METRICS:
            mean, half = ci95([s[key] for s in sums])
            rec[key], rec[f"{key}_ci95"] = mean, half
            cells.append("" if math.isnan(mean) else fmt.format(mean) if math.isnan(half)
                         else f"{fmt.format(mean)} ± {fmt.format(half).lstrip('+')}")
        md.append(f"| {algo} | {classes[algo]} | {len(sums)} | " + " | ".join(cells) + " |")
        csv_rows.append(rec)
    return "\n".join([*md, ""]), csv_rows


def _yardstick_class(data: dict[str, Any], label: str) -> str:
    """A planner's input class, from its rows."""

    return next((r["input_class"] for r in data["yardsticks"] if r.get("policy") == label), LOCAL)


def _failed_maps_figure(data: dict[str, Any], limit: int = 8):
    """The unseen maps where a planner of the generalisation table failed, with one failed route each:
    each algorithm's first seed, and the APF yardstick; None where nothing failed."""


    seen, sets, failed = set(), [], []  # sets: (label, generalisation rows); failed: (map name, label, route)
    for c in data["children"]:
        if not c.get("generalisation") or c["label"] in seen:
            continue
        seen.add(c["label"])
        sets.append((c["label"], c["generalisation"]))
    for label, per_seed in (data.get("yardstick_generalisation") or {}).items():
        sets.append((label, per_seed[0]))
    for label, rows in sets:
        failed += [(r["map"], label, r["failed_routes"][0]) for r in rows if r.get("failed_routes")]
    if not failed:
        return None
    maps = {s.name: s for s in generalisation_maps(len(sets[0][1]))}
    shown = failed[:limit]
    cols = min(4, len(shown))
    rows = math.ceil(len(shown) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), dpi=100, squeeze=False)
    for ax in axes.flat[len(shown):]:
        ax.axis("off")
    for ax, (name, label, route) in zip(axes.flat, shown, strict=False):
        plot_scenario(maps[name], routes={label: np.asarray(route)}, field=False, ax=ax, title=f"{name}: {label}")
    fig.suptitle(f"{data['name']}: unseen maps with a failed episode ({len(failed)} map-planner pairs, "
                 f"{len(shown)} shown; first seed of each algorithm and planner)")
    fig.tight_layout()
    return fig


def _write_failed_maps(data: dict[str, Any], out: Path) -> Path | None:
    """``out/generalisation_failures.png`` where an unseen map failed, else no such file
    (an earlier report's figure in ``out`` would show failures that are gone)."""

    path = out / "generalisation_failures.png"
    fig = _failed_maps_figure(data)
    if fig is None:
        path.unlink(missing_ok=True)
        return None
    return save_figure(fig, path)


def _table(data: dict[str, Any]) -> tuple[str, list[dict[str, Any]]]:
    groups: dict[tuple[str, str], dict[str, list[dict[str, Any]]]] = {}
    classes: dict[str, str] = {}
    for c in data["children"]:
        classes[c["label"]] = c["input_class"]
        for r in c["rows"]:
            groups.setdefault((r["scenario"], r["row"]), {}).setdefault(c["label"], []).append(r)
    for r in data["yardsticks"]:
        classes[r["policy"]] = r["input_class"]
        groups.setdefault((r["scenario"], r["row"]), {}).setdefault(r["policy"], []).append(r)
    md, csv_rows = [], []
    for (scenario, row_label), by_algo in sorted(groups.items()):
        any_row = next(iter(by_algo.values()))[0]
        mode = any_row["mode"] + (f", start jitter {any_row['jitter_radius']:g} / ±{any_row['jitter_heading_deg']:g}°"
                                  if any_row["jitter_radius"] or any_row["jitter_heading_deg"] else "")
        bound = any_row.get("shortest_length")
        md += [f"### {scenario}: {mode}, N = {any_row['episodes']} episodes per seed", ""]
        if bound:
            md += [f"Shortest collision-free length (lower bound of M_l): {bound:.1f}.", ""]
        md += ["| policy | inputs | seeds | " + " | ".join(h for _, h, _ in METRICS) + " |",
               "|---|---|---:|" + "---:|" * len(METRICS)]
        for algo, rows in by_algo.items():
            cells = []
            rec: dict[str, Any] = {"scenario": scenario, "mode": row_label, "algorithm": algo,
                                   "input_class": classes[algo], "seeds": len(rows), "episodes": any_row["episodes"]}
            for key, _, fmt in METRICS:
                values = [r.get(key, math.nan) for r in rows]
                if key == "return" and any(v is None or math.isnan(v) for v in values):
                    values = [math.nan]  # M_r of every seed or none: a mean over some seeds would pass for all
                mean, half = ci95(values)
                rec[key] = mean
                rec[f"{key}_ci95"] = half
                if math.isnan(mean):
                    cells.append("")
                elif math.isnan(half):
                    cells.append(fmt.format(mean))
                else:
                    cells.append(f"{fmt.format(mean)} ± {fmt.format(half).lstrip('+')}")
            md.append(f"| {algo} | {classes[algo]} | {len(rows)} | " + " | ".join(cells) + " |")
            csv_rows.append(rec)
        md.append("")
    return "\n".join(md), csv_rows


def _curves_figure(data: dict[str, Any]):
    stages = sorted({int(v) for c in data["children"] for _, v in c["history"]["train/stage"]}) or [0]
    fig, axes = plt.subplots(2, len(stages), figsize=(5.2 * len(stages), 7), dpi=110, squeeze=False)
    labels = sorted({c["label"] for c in data["children"]})
    for col, stage in enumerate(stages):
        for label in labels:
            for row, key in enumerate(("train/return_ma50", "train/success_rate_ma50")):
                series = []
                for c in data["children"]:
                    if c["label"] != label:
                        continue
                    st = dict(c["history"]["train/stage"])
                    pts = [(s, v) for s, v in c["history"][key] if int(st.get(s, -1)) == stage]
                    if len(pts) >= 2:
                        s0 = pts[0][0]
                        series.append(np.array([(s - s0, v) for s, v in pts]))
                if not series:
                    continue
                grid = np.linspace(0, min(s[-1, 0] for s in series), 100)
                ys = np.stack([np.interp(grid, s[:, 0], s[:, 1]) for s in series])
                ax = axes[row, col]
                ax.plot(grid, ys.mean(0), label=f"{label} ({len(series)} seeds)")
                if len(series) > 1:
                    ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.2)
        axes[0, col].set_title(f"stage {stage + 1}")
        axes[0, col].set_ylabel("episode return (MA 50)")
        axes[1, col].set_ylabel("success rate (MA 50)")
        axes[1, col].set_xlabel("timesteps in stage (thousands)")
        for r in range(2):
            axes[r, col].xaxis.set_major_formatter(lambda x, _pos: f"{x / 1000:g}")  # 150000 ticks run together
            axes[r, col].grid(alpha=0.3)
            axes[r, col].legend(fontsize=7)
    fig.suptitle(f"{data['name']}: training curves, mean and min-max band over seeds")
    fig.tight_layout()
    return fig


def _routes_figures(data: dict[str, Any]):
    figs = {}
    scenarios = sorted({r["scenario"] for c in data["children"] for r in c["rows"]})
    for sc in scenarios:
        routes = {}
        for c in data["children"]:
            for r in c["rows"]:
                if r["scenario"] == sc and r["row"] == "deterministic" and r.get("routes") and c["label"] not in routes:
                    routes[c["label"]] = np.asarray(r["routes"][0])
        for r in data["yardsticks"]:
            if r["scenario"] == sc and r["row"] == "deterministic" and r.get("routes") and r["policy"] not in routes:
                routes[r["policy"]] = np.asarray(r["routes"][0])
        if not routes:
            continue
        fig = plot_scenario(sc, routes=routes, title=f"{sc}: routes (deterministic, first seed)")
        mark_emergent(fig.axes[0], sc, routes)
        figs[sc] = fig
    return figs


def _open_study(study: str, out_dir: str | Path, tracking_uri: str | None, experiment: str):
    """The client, the parent run, its collected data (with evaluated children) and the output folder."""

    client = MlflowClient(default_tracking_uri(tracking_uri))
    parent = find_study(study, client, experiment)
    data = collect_study(client, parent)
    if not data["children"]:
        raise LookupError(f"study {study!r} has no evaluated runs yet")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return client, parent, data, out


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    path.write_text(buf.getvalue())
    return path


#: The paper's Tables 2-3 (single runs): (scenario, algorithm) -> M_s, M_r, M_a, M_l, M_t.
PAPER_TABLE: dict[tuple[str, str], tuple[float, ...]] = {
    ("test_unfamiliar", "PPO"): (0.0, math.nan, math.nan, math.nan, math.nan),
    ("test_unfamiliar", "SAC"): (1.0, 269.26, 14.10, 410.0, 0.57),
    ("test_unfamiliar", "TD3"): (1.0, 265.83, 44.01, 421.0, 0.55),
    ("test_sudden_threat", "TD3"): (0.0, math.nan, math.nan, math.nan, math.nan),
    ("test_sudden_threat", "SAC"): (0.96, 268.22, 14.90, 413.68, 0.59),
}


def _row_metric(child: dict[str, Any], scenario: str, row: str, key: str) -> float:
    for r in child["rows"]:
        if r["scenario"] == scenario and r["row"] == row:
            v = r.get(key, math.nan)
            return math.nan if v is None else float(v)
    return math.nan


def _fmt(v: float, fmt: str) -> str:
    return "–" if math.isnan(v) else fmt.format(v)


def _paper_table(data: dict[str, Any]) -> str:
    """The paper's numbers beside this study's, per test map and algorithm: success in
    every row, and the deterministic route's M_a, M_l, M_t (mean over seeds; worst seed)."""
    rows = list(dict.fromkeys(r["row"] for c in data["children"] for r in c["rows"]))
    scenarios = list(dict.fromkeys(r["scenario"] for c in data["children"] for r in c["rows"]))
    labels = sorted({c["label"] for c in data["children"]})
    classes = {c["label"]: c["input_class"] for c in data["children"]}
    planners: dict[str, list[dict[str, Any]]] = {}  # label: one pseudo-child per seed, its rows
    for r in data["yardsticks"]:
        classes[r["policy"]] = r["input_class"]
        seeds = planners.setdefault(r["policy"], [])
        kid = next((k for k in seeds if k["seed"] == r.get("study_seed")), None)
        if kid is None:
            seeds.append(kid := {"seed": r.get("study_seed"), "rows": []})
        kid["rows"].append(r)
    md = ["### Beside the paper", "",
          "The paper's numbers are single runs (its Tables 2-3); this study's are the mean over seeds, "
          "with the worst seed in brackets. M_a, M_l and M_t are the deterministic row's (the fixed start). "
          "The planners fly every seed's episodes, deterministic (– in the sampled rows); "
          "inputs: `local` (the paper's field and observation) or `map-wide` (solved from the whole map "
          "at flight time).", "",
          "| test map | policy | inputs | seeds | " + " | ".join(f"M_s {r}" for r in rows) + " | M_a | M_l | M_t (s) |",
          "|---|---|---|---:|" + "---:|" * (len(rows) + 3)]
    for sc in scenarios:
        for label in labels + [k[1] for k in PAPER_TABLE if k[0] == sc and k[1] not in labels] + list(planners):
            paper = PAPER_TABLE.get((sc, label))
            if paper is not None:
                md.append(f"| {sc} | the paper's {label} | local | 1 | {_fmt(paper[0], '{:.1%}')}" + " |" * len(rows)
                          + f" {_fmt(paper[2], '{:.1f}')} | {_fmt(paper[3], '{:.1f}')} | {_fmt(paper[4], '{:.2f}')} |")
            kids = planners.get(label) or [c for c in data["children"] if c["label"] == label]
            if not kids:
                continue
            cells = []
            for r in rows:
                v = [x for x in (_row_metric(c, sc, r, "success_rate") for c in kids) if not math.isnan(x)]
                cells.append(f"{_fmt(statistics.mean(v), '{:.1%}')} ({_fmt(min(v), '{:.1%}')})" if v else "–")
            for key, fmt, worst in (("smoothness", "{:.1f}", max), ("length", "{:.1f}", max),
                                    ("planning_seconds", "{:.3f}", max)):
                v = [x for x in (_row_metric(c, sc, "deterministic", key) for c in kids) if not math.isnan(x)]
                cells.append(f"{_fmt(statistics.mean(v), fmt)} ({_fmt(worst(v), fmt)})" if v else "–")
            name = label if label in planners else f"uavrl {label}"
            md.append(f"| {sc} | {name} | {classes[label]} | {len(kids)} | " + " | ".join(cells) + " |")
    return "\n".join([*md, ""])


def _seeds_table(data: dict[str, Any]) -> str:
    """Every seed on its own line: success in each row, the deterministic route's M_a and M_l
    on each test map (from the fixed start, and from jittered starts where the study has that
    row), success on the unseen maps (targets are asked of every seed), the minutes its
    training took and the commit of the worker that started it."""

    rows = list(dict.fromkeys(r["row"] for c in data["children"] for r in c["rows"]))
    scenarios = list(dict.fromkeys(r["scenario"] for c in data["children"] for r in c["rows"]))
    routes = [("deterministic", "det.")] + ([("jitter", "jitter")] if "jitter" in rows else [])
    order = " / ".join(scenarios)
    legend = f"Each cell: {order}. Training: minutes of wall clock to the trained policy (tag `uavrl.train_seconds`)"
    if any(c.get("train_minutes_from") == "sections" for c in data["children"]):
        legend += ("; ≥ marks a run trained before that tag: a lower bound, the sum of its `time/*` sections "
                   "(setup and the work between sections are not in them)")
    legend += (". Commit: the run's tag `git_commit`, the code of the worker that started it "
               "(a run resumed by a later worker keeps it)")
    metrics = [(key, row, f"{name} {label}") for key, name in (("smoothness", "M_a"), ("length", "M_l"))
               for row, label in routes]
    md = ["### Every seed", "", legend + ".", "",
          "| algorithm | inputs | seed | " + " | ".join(f"M_s {r}" for r in rows) + " | "
          + " | ".join(head for _, _, head in metrics) + " | unseen maps | training (min) | commit |",
          "|---|---|---:|" + "---:|" * (len(rows) + len(metrics) + 2) + "---|"]
    for c in data["children"]:
        cells = [" / ".join(_fmt(_row_metric(c, sc, r, "success_rate"), "{:.1%}") for sc in scenarios) for r in rows]
        for key, row, _ in metrics:
            cells.append(" / ".join(_fmt(_row_metric(c, sc, row, key), "{:.1f}") for sc in scenarios))
        gen = generalisation_summary(c["generalisation"])["success_rate"] if c.get("generalisation") else math.nan
        cells.append(_fmt(gen, "{:.1%}"))
        minutes = _fmt(c.get("train_minutes", math.nan), "{:.1f}")
        cells.append(("≥ " if c.get("train_minutes_from") == "sections" and minutes != "–" else "") + minutes)
        cells.append(f"`{c['commit'][:7]}`" if c.get("commit") else "–")
        md.append(f"| {c['label']} | {c['input_class']} | {c['seed']} | " + " | ".join(cells) + " |")
    return "\n".join([*md, ""])


#: The row whose batched time stands for the evaluation's cost: the first a study has of
#: these (the deterministic fixed-start row flies one route for all its copies).
_COST_ROWS = ("jitter", "stochastic-jitter", "stochastic", "deterministic")


def _cost_table(data: dict[str, Any]) -> str:
    """What each policy costs: training minutes per seed (mean, slowest), ``M_t`` at batch
    1 on each test map (the fixed start, deterministic) with the share of it spent solving
    the geodesic field, and the evaluation's time per 1,000 routes flown in one batch."""
    scenarios = list(dict.fromkeys(r["scenario"] for c in data["children"] for r in c["rows"]))
    rows = {r["row"] for c in data["children"] for r in c["rows"]}
    row = next((r for r in _COST_ROWS if r in rows), None)
    by_label: dict[str, list[dict[str, Any]]] = {}
    for c in data["children"]:
        by_label.setdefault(c["label"], []).append(c)
    for r in data["yardsticks"]:
        kids = by_label.setdefault(r["policy"], [])
        kid = next((k for k in kids if k["seed"] == r.get("study_seed")), None)
        if kid is None:
            kids.append(kid := {"seed": r.get("study_seed"), "rows": [], "input_class": r["input_class"]})
        kid["rows"].append(r)
    n = next((r["episodes"] for c in data["children"] for r in c["rows"] if r["row"] == row), 0)
    md = ["### Cost", "",
          f"Training: minutes of wall clock per seed, mean (slowest). M_t: one route at batch 1, "
          f"deterministic from the fixed start ({' / '.join(scenarios)}), mean over seeds; field solve: the "
          f"share of M_t spent solving the geodesic field (none on the paper's field; – where it was not "
          f"timed apart). Evaluation: "
          f"seconds per 1,000 routes flown in one batch (row `{row}`, N = {n} per seed); the planners are "
          "not trained and not timed at batch 1.", "",
          "| policy | inputs | seeds | training (min) | M_t batch 1 (s) | field solve | evaluation (s / 1,000 routes) |",
          "|---|---|---:|---:|---:|---:|---:|"]
    for label, kids in by_label.items():
        minutes = [k["train_minutes"] for k in kids if not math.isnan(k.get("train_minutes", math.nan))]
        lower = any(k.get("train_minutes_from") == "sections" for k in kids)
        train = (("≥ " if lower else "") + f"{statistics.mean(minutes):.1f} ({max(minutes):.1f})") if minutes else "–"
        planning = []
        for sc in scenarios:
            v = [x for x in (_row_metric(k, sc, "deterministic", "planning_seconds") for k in kids) if not math.isnan(x)]
            planning.append(_fmt(statistics.mean(v), "{:.3f}") if v else "–")
        solves = [(_row_metric(k, sc, "deterministic", "planning_field_seconds"),
                   _row_metric(k, sc, "deterministic", "planning_seconds")) for k in kids for sc in scenarios]
        shares = [f / t for f, t in solves if not math.isnan(f) and not math.isnan(t) and t > 0]
        nothing = kids[0]["input_class"] == "local" or (solves and all(f == 0.0 for f, _ in solves))
        solve = ("none" if nothing  # local inputs: the paper's field, nothing solved from the map
                 else f"{statistics.mean(shares):.0%}" if shares else "–")
        batched = [x for x in (_row_metric(k, sc, row, "seconds_per_trajectory_batched") for k in kids
                               for sc in scenarios) if not math.isnan(x)]
        md.append(f"| {label} | {kids[0]['input_class']} | {len(kids)} | {train} | "
                  f"{' / '.join(planning) if any(p != '–' for p in planning) else '–'} | "
                  f"{solve} | "
                  f"{_fmt(1000 * statistics.mean(batched), '{:.1f}') if batched else '–'} |")
    return "\n".join([*md, ""])


def _validation_table(data: dict[str, Any]) -> str:
    """Every policy on the selection family, where the median seed is chosen: mean over
    seeds of success, M_a and M_l in each mode (planners: deterministic)."""
    groups: dict[tuple[str, str, str], dict[str, list[dict[str, Any]]]] = {}
    classes: dict[str, str] = {}
    for c in data["children"]:
        classes[c["label"]] = c["input_class"]
        for r in c.get("validation") or []:
            groups.setdefault((r["scenario"], r["row"], r["mode"]), {}).setdefault(c["label"], []).append(r)
    if not groups:
        return ""
    for r in data.get("yardstick_validation") or []:
        classes[r["policy"]] = r["input_class"]
        groups.setdefault((r["scenario"], r["row"], r["mode"]), {}).setdefault(r["policy"], []).append(r)
    md = ["### The selection family (validation maps: where the median seed is chosen, never the test maps)", "",
          "| map | mode | N | policy | inputs | seeds | M_s | M_a | M_l |", "|---|---|---:|---|---|---:|---:|---:|---:|"]
    for (sc, _row, mode), by in sorted(groups.items()):
        for label, rows in by.items():
            cells = []
            for key, fmt in (("success_rate", "{:.1%}"), ("smoothness", "{:.2f}"), ("length", "{:.1f}")):
                mean, half = ci95([r.get(key, math.nan) for r in rows])
                cells.append(_fmt(mean, fmt) + ("" if math.isnan(half) else f" ± {fmt.format(half)}"))
            md.append(f"| {sc} | {mode} | {rows[0]['episodes']} | {label} | {classes[label]} | {len(rows)} | "
                      + " | ".join(cells) + " |")
    return "\n".join([*md, ""])


def _header(data: dict[str, Any], parent) -> str:
    seeds = sorted({c["seed"] for c in data["children"]})
    by_label: dict[str, list[dict[str, Any]]] = {}
    for c in data["children"]:
        by_label.setdefault(c["label"], []).append(c)
    basis = {median_basis(kids) for kids in by_label.values()}
    lines = [f"# Study {data['name']}", "",
             f"MLflow parent run `{parent.info.run_id}`; {len(data['children'])} child runs, seeds {seeds}. Each cell: "
             "mean ± half-width of the 95% confidence interval over seeds (Student t); means over successful "
             "episodes, as in the paper. "
             + ("The planners beside the learners fly the same maps, starts and episodes as each seed's evaluation."
                if any("kind" in r for r in data.get("yardsticks", [])) else
                "This study's planner cell predates planners flown on every seed's episodes: it holds the APF "
                "planner alone, on one seed's starts (`uavrl study RECIPE --reevaluate yardsticks` flies them all)."
                if data.get("yardsticks") else "This study flew no planners."), "",
             f"M_r in every table: {SCORING_REWARD}, for learners and planners alike"
             + ("; a row evaluated before M_r was scored so, on another field, leaves it out (`uavrl study RECIPE "
                "--reevaluate LABEL` fills it)." if data.get("legacy_return") else "."), "",
             "Inputs: " + ", ".join(f"{label} `{kids[0]['input_class']}`" for label, kids in sorted(by_label.items()))
             + " (`local`: the paper's field and observation; `map-wide`: anything solved from the whole map at "
             "flight time, the geodesic field or the route preview).", ""]
    if "test" in basis or data.get("selection_on_test_maps"):
        on = sorted(label for label, kids in by_label.items() if median_basis(kids) == "test")
        lines += ["**Chosen on the test maps:** the median seed " + (f"of {', '.join(on)} " if on else "")
                  + "is ranked on its test-map rows (not every seed has been flown on the selection family, "
                  "or the recipe says `allow_test_objective: true`), so these tables are not an unbiased "
                  "measure of it.", ""]
    else:
        lines += [f"The median seed of each algorithm is chosen on the selection family "
                  f"({data.get('selection') or 'validation maps'}), never on the test maps.", ""]
    return "\n".join(lines) + "\n"


def build_report(study: str, out_dir: str | Path, tracking_uri: str | None = None, experiment: str = "uavrl-studies",
                 log: bool = True) -> dict[str, Path]:
    """Write the report of ``study`` (a parent run id or a study name) to ``out_dir``."""

    client, parent, data, out = _open_study(study, out_dir, tracking_uri, experiment)
    md, rows = _table(data)
    gen_md, gen_rows = _generalisation_table(data)
    val_md = _validation_table(data)
    md = (_paper_table(data) + "\n" + _seeds_table(data) + "\n" + _cost_table(data) + "\n" + md
          + (("\n" + gen_md) if gen_md else "") + (("\n" + val_md) if val_md else ""))
    header = _header(data, parent)
    paths = {"tables.md": out / "tables.md", "tables.csv": out / "tables.csv"}
    paths["tables.md"].write_text(header + md)
    _write_csv(paths["tables.csv"], rows)
    if gen_rows:
        paths["generalisation.csv"] = _write_csv(out / "generalisation.csv", gen_rows)
    if (failures := _write_failed_maps(data, out)) is not None:
        paths["generalisation_failures.png"] = failures
    paths["training_curves.png"] = save_figure(_curves_figure(data), out / "training_curves.png")
    for sc, fig in _routes_figures(data).items():
        paths[f"routes_{sc}.png"] = save_figure(fig, out / f"routes_{sc}.png")
    if log:
        for p in paths.values():
            client.log_artifact(parent.info.run_id, str(p), "report")
    return paths


def median_basis(children: list[dict[str, Any]]) -> str:
    """Which rows the median seed is ranked on: ``"validation"`` (the study's selection
    family) where every child has them, else ``"test"`` (a study evaluated before it had a
    selection family; the report and the shipped README then say so)."""
    return "validation" if children and all(c.get("validation") for c in children) else "test"


def median_child(children: list[dict[str, Any]]) -> dict[str, Any]:
    """The median seed of one algorithm's children, not the best: ranked by mean success over
    every row of the selection family (:func:`median_basis`), then by lower deterministic
    ``M_a`` there; the lower median for an even count."""
    key = "validation" if median_basis(children) == "validation" else "rows"

    def score(c: dict[str, Any]) -> tuple[float, float]:
        succ = [r["success_rate"] for r in c[key]]
        det = [r["smoothness"] for r in c[key] if r["row"] == "deterministic" and not math.isnan(r["smoothness"])]
        return (statistics.mean(succ), -(statistics.mean(det) if det else math.inf))

    ranked = sorted(children, key=score)
    return ranked[(len(ranked) - 1) // 2]


def _row_command(path: Path, row: dict[str, Any], seed: int, index: int) -> str:
    """The ``uavrl evaluate`` line that flies one study row again (its mode, start jitter, N
    and evaluation seed), with the planners beside the policy."""
    parts = [f"uavrl evaluate {path}", f"--scenario {row['scenario']}", f"--episodes {row['episodes']}",
             f"--mode {row['mode']}"]
    if row.get("jitter_radius") or row.get("jitter_heading_deg"):
        parts.append(f"--jitter-radius {row['jitter_radius']:g} --jitter-heading {row['jitter_heading_deg']:g}")
    if row.get("seed") is not None:
        parts.append(f"--seed {row['seed']}")
    else:  # rows evaluated before they kept their seed: the study's rule (seed x 101, + the map's index)
        parts.append(f"--seed {seed * 101 + index}")
    return " ".join(parts) + (" --planners" if row["mode"] == "deterministic" else "")


def ship_policies(study: str, out_dir: str | Path, tracking_uri: str | None = None,
                  experiment: str = "uavrl-studies") -> dict[str, Path]:
    """Copy each algorithm's median-seed ``model.pt`` to ``out_dir/<label>.pt`` (with its
    provenance, :mod:`uavrl.config.provenance`) and write ``out_dir/README.md`` with its recipe,
    seed, commit, input class, what it needs at flight time, its metrics beside the
    planners' on the same episodes, and the command of each row, all read from MLflow."""


    client, parent, data, out = _open_study(study, out_dir, tracking_uri, experiment)
    by_label: dict[str, list[dict[str, Any]]] = {}
    for c in data["children"]:
        by_label.setdefault(c["label"], []).append(c)
    paths: dict[str, Path] = {}
    lines = [f"# Shipped policies of study `{data['name']}`", "",
             f"Written by `uavrl report {data['name']} --ship {out}` from MLflow parent run `{parent.info.run_id}`. "
             "Each file is the median seed of its algorithm, not the best one: ranked by mean success over every "
             "row of the study's selection family (validation maps, never the test maps), then by lower "
             "deterministic M_a there. Each table puts the planners beside the policy, flown on the same maps, "
             f"starts and episodes (the same evaluation seed); M_r is {SCORING_REWARD}.", ""]
    for label, kids in sorted(by_label.items()):
        c = median_child(kids)
        basis = median_basis(kids)
        run = client.get_run(c["run_id"])
        dest = out / f"{label.lower()}.pt"
        with tempfile.TemporaryDirectory() as tmp:
            state = load_checkpoint(find_model(c["run_id"], client.tracking_uri, tmp))
        recipe = recipe_from_mapping(state["recipe"], f"{c['run_id']}:{MODEL_ARTIFACT}", saved=True)
        known = provenance(recipe)
        state["provenance"] = known
        if "policy" not in state:  # trained before the network's config was saved: written in now
            with tempfile.TemporaryDirectory() as tmp:
                old = Path(tmp) / "model.pt"
                save_checkpoint(state, old)
                actor, _ = load_policy(old)
            state["policy"] = actor_config(actor, recipe.network, recipe.env.observation_size, known["input_class"])
        save_checkpoint(state, dest)  # written whole, then moved into place: no half-written policy file
        paths[label] = dest
        tags = run.data.tags
        help_ = "; ".join(f"{k}: {v}" for k, v in known["training_help"].items()) or "none"
        lines += [f"## `{dest.name}`: {label}", "",
                  f"- input class **{known['input_class']}**; at flight time it needs {known['flight_inputs']}",
                  f"- help in training only: {help_}",
                  f"- recipe `{tags.get('recipe', run.data.params.get('name', '?'))}`, algorithm "
                  f"`{run.data.params.get('algorithm.name', '?')}`, seed {c['seed']} of "
                  f"{sorted(k['seed'] for k in kids)}, commit `{tags.get('git_commit', tags.get('mlflow.source.git.commit', '?'))}`, "
                  f"MLflow run `{c['run_id']}`; {dest.stat().st_size / 1024:.0f} KiB",
                  "- median chosen on " + ("the selection family (validation maps)" if basis == "validation" else
                                           "**the test maps** (not every seed has been flown on the selection family)"),
                  "", "| map | mode | N | policy | inputs | M_s | M_r | M_a | M_l | gap to shortest |",
                  "|---|---|---:|---|---|---:|---:|---:|---:|---:|"]
        commands = []
        for r in c["rows"]:
            mode = r["row"]
            same = [y for y in data["yardsticks"] if y["scenario"] == r["scenario"] and y.get("row") == mode
                    and y.get("study_seed") == c["seed"]]
            for who, x in [(label, r), *((y["policy"], y) for y in same)]:
                gap = x.get("length_gap", math.nan)
                lines.append(f"| {x['scenario']} | {mode} | {x['episodes']} | {who} | "
                             f"{x.get('input_class', known['input_class'] if who == label else '')} | "
                             f"{x['success_rate']:.2%} | {_fmt(x.get('return', math.nan), '{:.1f}')} | "
                             f"{_fmt(x['smoothness'], '{:.2f}')} | {_fmt(x['length'], '{:.1f}')} | "
                             f"{'' if gap is None or math.isnan(gap) else format(gap, '+.1%')} |")
            maps = list(dict.fromkeys(x["scenario"] for x in c["rows"]))  # the study's order of its maps
            commands.append(_row_command(dest, r, c["seed"], maps.index(r["scenario"])))
        lines += ["", "Each row again (M_t apart, which `--planning-trajectories` times on this machine):", "",
                  "```bash", *commands, "```"]
        if c.get("generalisation"):
            g = generalisation_summary(c["generalisation"])
            lines += ["", f"Generalisation ({g['maps']:.0f} unseen maps): success {g['success_rate']:.1%}, "
                      f"{g['maps_always_solved']:.0f} maps solved in every episode, length gap {g['length_gap']:+.1%}, "
                      f"M_a {g['smoothness']:.2f}."]
        lines.append("")
    readme = out / "README.md"
    readme.write_text("\n".join(lines))
    paths["README.md"] = readme
    return paths

"""The evaluation's Markdown report (`report`), one function per section, and the JSON-safe metrics (`strip`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from app.learning.evaluation.latent import INTERPOLATION_STEPS
from app.learning.evaluation.targets import Target
from app.learning.measures import STRAIGHT_WRIST_DEG
from app.learning.studies import efficiency_table, spread_table
from app.learning.sweeps import SweepReport, sweep_table

_HEAD = ("| frames | J1 | J2 | J3 | J4 | J5 | J6 | J7 | J5+J7 | mean (deg) | mean, bent wrist | tool median (cm) | "
         "tool p95 (cm) | cos sim |")
#: The header of every end-to-end table (sections 5 and 6).
E2E_HEAD = f"| data {_HEAD}\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"


def _fmt(v: Sequence[float]) -> str:
    return " | ".join(f"{x:.2f}" for x in v)


def _e2e_row(label: str, r: dict[str, Any]) -> str:
    return (f"| {label} | {r['frames']} | {_fmt(r['joint_mae_deg'])} | {r['roll_mae_deg']:.2f} | "
            f"{r['joint_mae_mean_deg']:.2f} | {r['joint_mae_mean_bent_wrist_deg']:.2f} | {r['tool_cm_median']:.2f} | {r['tool_cm_p95']:.2f} | "
            f"{r['cos_mean']:.3f} |")


def report(m: dict[str, Any], targets: list[Target], figures: list[str]) -> str:
    """The whole report.md: the header with the targets, then each section the metrics hold."""
    parts = (_header(m, targets), _reconstruction(m), _interpolation(m), _correlation(m), _latent_mae(m),
             _end_to_end(m), _novel(m), _sweeps(m), _reachability(m), _spread(m), _efficiency(m),
             _figure_list(figures))
    return "\n".join(line for part in parts for line in part)


def _header(m: dict[str, Any], targets: list[Target]) -> list[str]:
    return [
        "# Evaluation report",
        "",
        f"Bundle `{m['bundle']['id']}` ({m['bundle']['path']}), written by `{m['command']}` in "
        f"{m['seconds']:.0f} s on {m['machine']}. Seed {m['seed']}.",
        "",
        "## Targets (issue 3)",
        "",
        "| target | limit | measured | verdict |",
        "|---|---|---|---|",
        *[t.row() for t in targets],
        "",
    ]


def _reconstruction(m: dict[str, Any]) -> list[str]:
    v = m["vae"]
    return [
        "## 1. VAE reconstruction on held-out robot trajectories",
        "",
        f"Robot dataset test split: {v['windows']} windows [2, 14] from {v['trajectories']} trajectories never "
        f"used in training (dataset {m['robot_dataset']['hash'][:12]}; the bundle's VAE was trained on "
        f"{m['robot_dataset']['bundle_hash'][:12] or 'an unrecorded dataset'}"
        f"{'' if m['robot_dataset']['matches'] else ' - NOT this dataset: the split may not be held out'}). "
        "Encoder mean -> decoder -> atan2, |error| wrapped to 180 deg.",
        "",
        "| | J1 | J2 | J3 | J4 | J5 | J6 | J7 | mean | worst |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| both steps (deg) | {_fmt(v['joint_mae_deg'])} | {np.mean(v['joint_mae_deg']):.2f} | "
        f"{np.max(v['joint_mae_deg']):.2f} |",
        f"| step 0, the command (deg) | {_fmt(v['step0_mae_deg'])} | {np.mean(v['step0_mae_deg']):.2f} | "
        f"{np.max(v['step0_mae_deg']):.2f} |",
        "",
        "![VAE reconstruction](vae_reconstruction.png)",
        "",
    ]


def _interpolation(m: dict[str, Any]) -> list[str]:
    lines = [
        "## 2. Smoothness of decoded latent interpolations",
        "",
        f"{m['interpolation']['trials']} trials of {INTERPOLATION_STEPS} steps from one fixed prior sample to a "
        "new one each; the decoded command step's joints (deg). Largest joint step per interpolation step, "
        "against the largest step of the straight joint-space line between the same two decoded end points.",
        "",
        "| model | max step median (deg) | p95 | worst | straight-line step median | ratio median | ratio p95 | "
        "trials with a step > 10 deg |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, st in m["studies"].items():
        ms = st["max_step_deg"]
        lines.append(f"| {label} | {ms['median']:.2f} | {ms['p95']:.2f} | {ms['max']:.2f} | "
                     f"{st['straight_step_deg_median']:.2f} | {st['ratio']['median']:.2f} | "
                     f"{st['ratio']['p95']:.2f} | {100 * st['jumps_over_10deg']:.1f} % |")
    return lines + [
        "",
        "![interpolation](interpolation.png)",
        "",
    ]


def _correlation(m: dict[str, Any]) -> list[str]:
    lines = [
        "## 3. Latent-feature / joint correlation",
        "",
        "Pearson correlation of each latent feature with each decoded joint over all trials and steps of "
        "section 2 (one start vector fixed, the paper's protocol). Selectivity: for each joint the largest "
        "|correlation| over the latent features, averaged over joints (higher: each joint has its own feature); "
        "spread: the mean |correlation| of the whole matrix.",
        "",
        "| model | schedule | selectivity | spread | its reconstruction MAE (deg) |",
        "|---|---|---|---|---|",
    ]
    for label, st in m["studies"].items():
        lines.append(f"| {label} | {st['schedule']} | {st['selectivity']:.3f} | {st['spread']:.3f} | "
                     f"{st['reconstruction_mae_deg']:.2f} |")
    return lines + [
        "",
        *[f"Comparison VAE ({ {True: 'annealed', False: 'no annealing'}.get(c['anneal'], 'given') }): "
          f"{c['where']}; settings {json.dumps(c['settings'])}." for c in m["comparison"]],
        "",
        "![latent correlation](latent_correlation.png)",
        "",
    ]


def _latent_mae(m: dict[str, Any]) -> list[str]:
    lines = [
        "## 4. Mapper latent MAE",
        "",
    ]
    if m.get("mapper_latent_mae"):
        ml = m["mapper_latent_mae"]
        lines += [f"Profile 1, held-out actions ({ml['frames']} frames): mean {ml['mean']:.4f} "
                  f"(per latent: {', '.join(f'{x:.3f}' for x in ml['per_latent'])}); on its training actions: "
                  f"{ml['train_mean']:.4f}.", ""]
    else:
        lines += ["The bundle has no mapper.", ""]
    return lines


def _end_to_end(m: dict[str, Any]) -> list[str]:
    return [
        "## 5. End-to-end: operator angles -> mapper -> decoder step 0 -> robot joints",
        "",
        "Against the robot configuration each pair was recorded with. Tool position through the Gen3 "
        "kinematics; orientation as the cosine similarity of the tool's approach (z) axes. Profile 1 trained "
        "the mapper (its held-out actions are the test rows); profiles 2-4 never took part. 'Mean, bent wrist': "
        f"the joint MAE without the frames whose wrist is straight (|J6| < {STRAIGHT_WRIST_DEG:g} deg), where J5 "
        "and J7 are coaxial and the operator's angles cannot say how the robot splits their sum "
        "(docs/operator_model.md): there a J5/J7 error that keeps their sum moves neither the tool nor its "
        "orientation. J5+J7: the error of that sum (the forearm's roll, which the operator's pronation shows).",
        "",
        *([] if m.get("operator_dataset", {}).get("matches", True) else [
            f"Note: the bundle's mapper was trained on operator pairs {m['operator_dataset']['bundle_hash'][:12]}, "
            f"not on the pairs this code builds ({m['operator_dataset']['hash'][:12]}): the action set or its "
            "generation changed since. The test actions are still never trained on (held out by action), but "
            "retrain the bundle (`embody train default`) to evaluate the current data.", ""]),
        "**VAE pipeline**",
        "",
        E2E_HEAD,
        *[_e2e_row(label, r["pipeline"]) for label, r in m["end_to_end"].items() if "pipeline" in r],
        "",
        "**Direct baseline** (same network predicting the 14 robot values)",
        "",
        E2E_HEAD,
        *[_e2e_row(label, r["baseline"]) for label, r in m["end_to_end"].items() if "baseline" in r],
        "",
        "![end to end](end_to_end.png)",
        "",
    ]


def _novel(m: dict[str, Any]) -> list[str]:
    lines = [
        "## 6. Configurations absent from training: VAE pipeline vs direct baseline",
        "",
    ]
    nv = m.get("novel")
    if nv:
        lines += [
            f"{nv['actions']} new random mimicable multi-joint actions (seed {nv['seed']}), mimicked by profile 1: "
            f"{nv['pipeline']['frames']} frames. Away from their start poses, their nearest profile-1 training "
            f"configuration is a median {nv['nn_deg_median']:.1f} deg away in joint space (Euclidean over the 7 "
            f"joints; the held-out test actions: {nv['test_nn_deg_median']:.1f} deg).",
            "",
            E2E_HEAD,
            _e2e_row("pipeline", nv["pipeline"]),
            *([_e2e_row("baseline", nv["baseline"])] if "baseline" in nv else []),
            "",
            "![novel](novel_comparison.png)",
            "",
        ]
    return lines


def _sweeps(m: dict[str, Any]) -> list[str]:
    sw = m.get("sweeps")
    if not sw:
        return []
    return [
        "## 7. Correspondence sweeps",
        "",
        f"Each mapped operator angle swept by +-{sw['span_deg']:g} deg ({sw['steps']} points, the other 11 angles "
        f"held) from {sw['n_poses']} random base poses per angle and set (seed {sw['seed']}; the same sweeps for "
        "both pipelines). *Inside*: every frame inside the operator's comfortable ranges (the training ranges "
        "through the nominal correspondence), at least 3 motions 10 deg or more from rest; wrist flexion from "
        "bent wrists held near the flexion plane. *Edge*: the swept motion starts from 5 deg inside one end of "
        "its comfortable range to 30 deg beyond it, each other motion at or beyond an edge with probability 1/3 "
        "(the wrist half of the time straight). *Dominant*: the paired joint's path length is the largest of "
        "the seven; *monotonic*: it moves against its net direction by at most 0.25 deg in total; "
        "*direction*: its net change has the nominal correspondence's sign; *spin*: the part of the J5 and J7 "
        "changes that cancels in J5+J7, summed over the sweep's steps (deg per 30 deg sweep; not a target for "
        "wrist flexion, where the correspondence turns J5 against J7). Definitions: app/learning/sweeps.py.",
        "",
        sweep_table(sw["reports"]),
        "",
        *[f"{label}: {sum(c.passed for c in r.checks())} of {len(r.checks())} sweep targets met."
          for label, r in sw["reports"].items()],
        "",
    ]


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _reach_row(label: str, r: dict[str, Any]) -> str:
    axis_deg = np.degrees(np.arccos(np.clip([r["axis_cos_median"], r["axis_cos_p5"]], -1.0, 1.0)))
    return (f"| {label} | {r['targets']} | {_pct(r['reached_axis'])} | {_pct(r['reached_pose'])} | "
            f"{_pct(r['reached_axis_from_nominal'])} | "
            f"{r['axis_cm_median']:.2f} / {r['axis_cm_p95']:.2f} | {axis_deg[0]:.2f} / {axis_deg[1]:.2f} | "
            f"{r['pose_cm_median']:.2f} | {r['pose_deg_median']:.2f} / {r['pose_deg_p95']:.2f} |")


_REACH_HEAD = ("| pipeline | targets | reached (1 cm, cosine) | reached (1 cm, pose) | reached (cosine) from the "
               "nominal start | axis search: position median / p95 (cm) | axis angle median / p95 (deg) | pose "
               "search: position median (cm) | rotation median / p95 (deg) |\n|---|---|---|---|---|---|---|---|---|")


def _breakdown_table(pipelines: dict[str, dict[str, Any]]) -> list[str]:
    """One row per region bin: its targets and each pipeline's shares (axis / pose)."""
    labels = list(pipelines)
    first = pipelines[labels[0]]["breakdown"]
    lines = ["| region | bin | targets | " + " | ".join(f"{lab}: reached (cosine / pose)" for lab in labels) + " |",
             "|---|---|---|" + "---|" * len(labels)]
    for region, rows in first.items():
        for k, row in enumerate(rows):
            cells = []
            for lab in labels:
                other = pipelines[lab]["breakdown"][region][k]
                cells.append(f"{_pct(other['reached_axis'])} / {_pct(other['reached_pose'])}")
            label = region.replace("|", "\\|")  # |J6| inside a Markdown table
            lines.append(f"| {label} | {row['bin']} | {row['targets']} | " + " | ".join(cells) + " |")
    return lines


def _reachability(m: dict[str, Any]) -> list[str]:
    rc = m.get("reachability")
    if not rc or not rc["pipelines"]:
        return []
    lines = [
        "## 8. Reachability: the tool poses the operator's ranges reach",
        "",
        f"{rc['targets']} configurations of the robot dataset's held-out test split, inside the paper's training "
        f"ranges (seed {rc['seed']}). For each, the 12 operator angles are searched inside the bundle's input "
        "ranges for its tool pose: projected Adam through the differentiable pipeline (mapper or baseline -> "
        f"decoder step 0 -> forward kinematics), {rc['steps']} steps from {rc['starts']} starts (the nominal "
        "correspondence's image of the configuration, clamped into the ranges, and random points of them), once "
        "on position and approach axis, once on position and full orientation. Every result is verified through "
        "the served pipeline (FastPipeline, with its clamp). *From the nominal start*: reached by the search "
        "from the pose a person mimicking the configuration would show, alone. *Reached (cosine)*: within "
        f"{rc['position_cm']:g} cm and a tool-axis cosine of at least {rc['cosine']:g}; *reached (pose)*: within "
        f"{rc['position_cm']:g} cm and {rc['angle_deg']:g} deg of the full orientation. The errors are those of "
        "the best candidate per target. Definitions: app/learning/reachability.py.",
        "",
        _REACH_HEAD,
        *[_reach_row(label, r) for label, r in rc["pipelines"].items()],
        "",
        "Where it fails: the shares per region of the targets (|J6|: the wrist's bend; J5, J7 wrapped about "
        "their training ranges' middles; the approach axis' elevation, +90 deg pointing up).",
        "",
        *_breakdown_table(rc["pipelines"]),
        "",
        "![reachability](reachability.png)",
        "",
    ]
    if rc["wide"]:
        lines += [
            f"A wider set, no target: {rc['wide_targets']} configurations drawn within the Gen3's own joint limits "
            "(the continuous joints over one turn) whose arm clears itself, the table and the operator's keep-out "
            "box, with the tool above the table and in front of the operator (x > 0).",
            "",
            _REACH_HEAD,
            *[_reach_row(label, r) for label, r in rc["wide"].items()],
            "",
            *_breakdown_table(rc["wide"]),
            "",
        ]
    if rc["bundles"]:
        labels = [lab for lab in rc["pipelines"] if all(lab in row for row in rc["bundles"])]
        lines += [
            f"Over {len(rc['bundles'])} bundles (the same held-out targets):",
            "",
            "| bundle | " + " | ".join(f"{lab}: reached (cosine / pose)" for lab in labels) + " |",
            "|---|" + "---|" * len(labels),
            *[f"| {row['bundle']} | " + " | ".join(f"{_pct(row[lab]['reached_axis'])} / "
                                                    f"{_pct(row[lab]['reached_pose'])}" for lab in labels) + " |"
              for row in rc["bundles"]],
        ]
        for key, what in (("reached_axis", "cosine"), ("reached_pose", "pose")):
            cells = []
            for lab in labels:
                values = [row[lab][key] for row in rc["bundles"]]
                cells.append(f"{_pct(np.mean(values))} [{_pct(min(values))}, {_pct(max(values))}]")
            lines.append(f"| mean [min, max], {what} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _spread(m: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for sp in m.get("spread", []):
        lines += [f"## 9. Spread over {sp['what']}", "", sp["note"], "", spread_table(sp["aggregate"], sp["runs"]), ""]
    return lines


def _efficiency(m: dict[str, Any]) -> list[str]:
    de = m.get("data_efficiency")
    if not de:
        return []
    return [
        "## 10. Data efficiency: the figures against demonstration time",
        "",
        f"{de['note']} Seed {de['seed']}, one run per length.",
        "",
        efficiency_table(de["rows"]),
        "",
        "![data efficiency](data_efficiency.png)",
        "",
    ]


def _figure_list(figures: list[str]) -> list[str]:
    return ["## Figures", "", *[f"- [{f}]({f})" for f in figures], ""]


def strip(x: Any) -> Any:
    """JSON-safe copy of the metrics (arrays to lists, example trajectories dropped)."""
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items() if k != "example"}
    if isinstance(x, np.ndarray):
        return x.round(6).tolist()
    if isinstance(x, list | tuple):
        return [strip(v) for v in x]
    if isinstance(x, np.floating | np.integer):
        return x.item()
    if isinstance(x, SweepReport):
        return x.to_dict()
    return x

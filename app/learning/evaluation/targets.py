"""The report's targets: each a measured figure against its limit, stated PASS/MISS with the margin."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Target:
    """One target: `measured` must be at most `limit` (`at_least`: at least `limit`)."""

    name: str
    measured: float
    limit: float
    unit: str
    at_least: bool = False

    @property
    def passed(self) -> bool:
        return bool(self.measured >= self.limit if self.at_least else self.measured <= self.limit)

    def row(self) -> str:
        verdict = "PASS" if self.passed else "MISS"
        margin = self.limit - self.measured
        if self.at_least:
            how = f"{abs(margin):.2f} {self.unit} {'under' if margin > 0 else 'over'}"
            return (f"| {self.name} | >= {self.limit:g} {self.unit} | {self.measured:.2f} {self.unit} | "
                    f"{verdict} ({how}) |")
        how = f"{abs(margin):.2f} {self.unit} {'under' if margin >= 0 else 'over'}"
        return f"| {self.name} | <= {self.limit:g} {self.unit} | {self.measured:.2f} {self.unit} | {verdict} ({how}) |"



def evaluation_targets(m: dict[str, Any]) -> list[Target]:
    """The VAE targets on the whole window (what the VAE reconstructs) and on its command step (what drives the
    robot), both stated so neither hides the other; the pipeline's on profile 1's held-out actions."""
    targets = [
        Target("VAE reconstruction (window), mean joint MAE", float(np.mean(m["vae"]["joint_mae_deg"])), 1.0, "deg"),
        Target("VAE reconstruction (window), worst joint", float(np.max(m["vae"]["joint_mae_deg"])), 2.0, "deg"),
        Target("VAE reconstruction (command step), mean joint MAE", float(np.mean(m["vae"]["step0_mae_deg"])), 1.0,
               "deg"),
        Target("VAE reconstruction (command step), worst joint", float(np.max(m["vae"]["step0_mae_deg"])), 2.0,
               "deg"),
    ]
    p1 = m["end_to_end"].get("profile 1, test actions", {}).get("pipeline")
    if p1:
        targets += [Target("pipeline, profile 1 held-out joint MAE", p1["joint_mae_mean_deg"], 3.0, "deg"),
                    Target("pipeline, profile 1 held-out median tool error", p1["tool_cm_median"], 2.0, "cm")]
    reach = (m.get("reachability") or {}).get("pipelines", {})
    if "VAE pipeline" in reach:
        targets.append(Target("pipeline, reachability of held-out configurations (1 cm, cosine 0.97)",
                              100.0 * reach["VAE pipeline"]["reached_axis"], 95.0, "%", at_least=True))
    return targets


def as_records(targets: list[Target]) -> list[dict[str, Any]]:
    return [{"name": t.name, "measured": t.measured, "limit": t.limit, "unit": t.unit, "passed": t.passed,
             **({"at_least": True} if t.at_least else {})} for t in targets]

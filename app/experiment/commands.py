"""`embody experiment reach`: the paper's target-reaching experiment through the real service; `embody experiment
calibration`: other people through the console's calibration flow."""

from __future__ import annotations

import argparse

from app.core.lazy import lazy


def register(subparsers: argparse._SubParsersAction) -> None:
    experiment = subparsers.add_parser("experiment", help="the paper's experiments, in simulation")
    sub = experiment.add_subparsers(dest="experiment_command", metavar="NAME", required=True)
    reach = sub.add_parser("reach", help="simulated participants reach the three targets through the service")
    reach.add_argument("--participants", default="1,2,3,4", help="operator profiles, comma-separated")
    reach.add_argument("--trials", type=int, default=5)
    reach.add_argument("--pipeline", choices=("vae", "baseline", "both"), default="both")
    reach.add_argument("--timeout", type=float, default=30.0, help="s allowed per target")
    reach.add_argument("--settle", type=float, default=5.0, help="s holding the start pose before each trial")
    reach.add_argument("--seed", type=int, default=0)
    reach.add_argument("--driver", default="sim", help="the arm: sim (kinematic) or mujoco (physics)")
    reach.add_argument("--model", default=None, help="bundle (default models/default.safetensors)")
    reach.add_argument("--out", default="reports/experiment")
    reach.add_argument("--merge", nargs="+", metavar="DIR", default=None,
                       help="run nothing: one report (in --out) from earlier runs' reach_trials.json in DIR ...")
    reach.set_defaults(func=lazy("app.experiment.reach:cli_main"))
    calib = sub.add_parser("calibration", help="simulated people go through the console's calibration flow; "
                           "their held-out figures without and after it")
    calib.add_argument("--profiles", default="2,3,4", help="operator profiles, comma-separated")
    calib.add_argument("--steps", type=int, default=None, help="fine-tune steps (default: the job's)")
    calib.add_argument("--takes", choices=("console", "short"), default="console",
                       help="console: the console's calibration takes (twenty, inside 2 minutes); short: their "
                       "first eight")
    calib.add_argument("--seed", type=int, default=0)
    calib.add_argument("--model", default=None, help="bundle (default models/default.safetensors)")
    calib.add_argument("--out", default="reports/experiment")
    calib.set_defaults(func=lazy("app.experiment.calibration:cli_main"))

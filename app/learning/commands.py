"""`embody dataset robot|operator`, `embody train vae|mapper|baseline`, `embody evaluate`.

Arguments are declared here (so `embody --help` needs no torch); each handler imports its module lazily.
"""

from __future__ import annotations

import argparse

from app.core.lazy import lazy as _lazy


def register(subparsers: argparse._SubParsersAction) -> None:
    dataset = subparsers.add_parser("dataset", help="generate the training datasets")
    ds = dataset.add_subparsers(dest="dataset_command", metavar="KIND", required=True)

    robot = ds.add_parser("robot", help="the robot trajectory dataset (replaces the paper's MoveIt step)")
    robot.add_argument("--trajectories", "-n", type=int, default=500, help="number of start/end pose pairs")
    robot.add_argument("--seed", type=int, default=0)
    robot.add_argument("--robot", default="gen3")
    robot.add_argument("--rate", type=float, default=10.0, help="resampling rate (Hz)")
    robot.add_argument("--out", default=None, help="default: data/robot_trajectories.safetensors")
    robot.add_argument("--workers", type=int, default=0, help="processes (0: one per core)")
    robot.set_defaults(func=_lazy("app.learning.robot_dataset:cli_main"))

    operator = ds.add_parser("operator", help="paired (operator angles, robot latent) data from an operator profile")
    operator.add_argument("--profile", type=int, default=1, help="operator profile (1..4)")
    operator.add_argument("--seed", type=int, default=0)
    operator.add_argument("--bundle", default=None, help="bundle whose VAE encodes the robot windows "
                          "(default: models/default.safetensors)")
    operator.add_argument("--vae", default=None, help="a VAE-only bundle to encode with instead of --bundle")
    operator.add_argument("--actions", choices=("extended", "paper"), default=None,
                          help="demonstrations: 'extended' (default: the 86 and 48 extra multi-joint actions) or "
                               "'paper' (the 86)")
    operator.add_argument("--out", default=None, help="default: data/operator_profile<N>.safetensors")
    operator.set_defaults(func=_lazy("app.learning.operator_dataset:cli_main"))

    train = subparsers.add_parser("train", help="train the GRU-VAE, the latent mapper or the direct baseline")
    tr = train.add_subparsers(dest="train_command", metavar="MODEL", required=True)
    for name, help_text in (("vae", "GRU-based VAE over [2, 14] robot windows"),
                            ("mapper", "operator angles -> VAE latent"),
                            ("baseline", "operator angles -> 14 robot values directly (the paper's comparison)"),
                            ("default", "the whole chain that makes models/default.safetensors")):
        p = tr.add_parser(name, help=help_text)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", default=None, help="bundle to write")
        p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1 ...")
        p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
        p.add_argument("--steps", type=int, default=None, help="optimiser steps (default: the fast schedule)")
        p.add_argument("--batch-size", type=int, default=None)
        p.add_argument("--paper-schedule", action="store_true",
                       help="the paper's schedule (1,500 VAE epochs at batch 1,024,000; 500 mapper epochs at 256)")
        p.add_argument("--paper", action="store_true",
                       help="the paper's configuration: dropout 0.5, latent MAE alone, the 86 actions, 500 epochs "
                            "(default: the shipped method, docs/learning.md)")
        p.add_argument("--vae", default=None, help="default: a VAE bundle from `embody train vae` to use instead "
                       "of training one (trained on the current robot dataset)")
        p.add_argument("--dataset", default=None, help="robot dataset (vae) or operator pairs (mapper, baseline)")
        p.add_argument("--bundle", default=None, help="bundle to start from / add to")
        p.add_argument("--no-anneal", action="store_true", help="vae: constant beta instead of the cyclical schedule")
        p.set_defaults(func=_lazy("app.learning.training.cli:cli_main"))

    evaluate = subparsers.add_parser("evaluate", help="write the Markdown evaluation report with figures")
    evaluate.add_argument("--bundle", default=None, help="default: models/default.safetensors")
    evaluate.add_argument("--out", default="reports/evaluation", help="folder for report.md and figures")
    evaluate.add_argument("--trials", type=int, default=10000, help="latent interpolation trials")
    evaluate.add_argument("--seed", type=int, default=0)
    evaluate.add_argument("--sweep-poses", type=int, default=200,
                          help="base poses per angle and set of the correspondence sweeps (0: none)")
    evaluate.add_argument("--seeds", type=int, default=0,
                          help="also retrain the mapper and baseline with this many seeds and report the spread")
    evaluate.add_argument("--bundles", nargs="+", default=None, metavar="BUNDLE",
                          help="also report the spread of the mapping's figures over these bundles")
    evaluate.add_argument("--data-efficiency", nargs="*", type=float, default=None, metavar="MINUTES",
                          help="also report the figures against demonstration minutes (default 2 5 10 20 40)")
    evaluate.add_argument("--reach-targets", type=int, default=500,
                          help="held-out configurations of the reachability section (0: none)")
    evaluate.add_argument("--reach-wide", type=int, default=500,
                          help="configurations of the reachability section's wider set (0: none)")
    evaluate.add_argument("--no-build", action="store_true",
                          help="exit with the command to run instead of building a missing robot dataset")
    evaluate.set_defaults(func=_lazy("app.learning.evaluation.cli:cli_main"))

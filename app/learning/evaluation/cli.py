"""`embody evaluate` (arguments in app.learning.commands): write the report, print where and the verdicts."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import torch

from app.core.errors import DatasetError, EmbodyError
from app.core.paths import models_dir
from app.learning.bundle import load_bundle
from app.learning.evaluation.run import REACH_TARGETS, evaluate
from app.learning.robot_dataset import (
    default_path,
    generate_robot_dataset,
    load_robot_dataset,
    save_robot_dataset,
)
from app.learning.studies import DEMO_MINUTES
from app.learning.sweeps import N_POSES


def robot_dataset_for_cli(build: bool) -> Any:
    """The default robot dataset; when it is missing, built here with one line saying so (`build`) or an
    `EmbodyError` naming the command that builds it."""

    path = default_path()
    if not path.exists():
        if not build:
            raise DatasetError(f"the robot dataset {path} is missing: build it with `embody dataset robot` "
                               "(or run without --no-build to build it here)")
        print(f"the robot dataset {path} is missing: building it now (embody dataset robot)", file=sys.stderr)
        arrays, meta = generate_robot_dataset(progress=False)
        save_robot_dataset(arrays, meta, path)
    try:
        return load_robot_dataset(path)
    except DatasetError as exc:
        raise DatasetError(f"{exc}; rebuild it with `embody dataset robot`") from None


def cli_main(args: argparse.Namespace) -> int:
    """`embody evaluate`: write the report, print where and the target verdicts. A missing or unreadable bundle
    or dataset is one line on stderr and exit status 2."""

    # One thread: these networks are tiny, and on a shared 2-core machine two threads ran the comparison VAEs'
    # training 2.5x slower (2000 steps: 39 s on one thread, 98 s on two, measured side by side under load).
    torch.set_num_threads(1)
    bundles = [Path(b) for b in (getattr(args, "bundles", None) or [])]
    bundle = Path(args.bundle) if args.bundle else (bundles[0] if bundles else models_dir() / "default.safetensors")
    minutes = getattr(args, "data_efficiency", None)
    command = " ".join(["embody evaluate", *sys.argv[2:]]) if len(sys.argv) > 1 else "embody evaluate"
    try:
        for b in [bundle, *bundles]:
            load_bundle(b)  # refuse a bad bundle before any work
        robot_ds = robot_dataset_for_cli(build=not getattr(args, "no_build", False))
        m = evaluate(bundle, args.out, trials=args.trials, seed=args.seed, robot_dataset=robot_ds, command=command,
                     sweep_poses=getattr(args, "sweep_poses", N_POSES), seeds=getattr(args, "seeds", 0),
                     bundles=bundles, demo_minutes=(tuple(minutes) or DEMO_MINUTES) if minutes is not None else (),
                     reach_targets=getattr(args, "reach_targets", REACH_TARGETS),
                     reach_wide=getattr(args, "reach_wide", REACH_TARGETS))
    except (EmbodyError, ValueError, OSError) as exc:
        print(f"embody evaluate: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {Path(args.out) / 'report.md'} ({len(m['figures'])} figures) in {m['seconds']:.0f} s")
    for t in m["targets"]:
        print(f"  {'PASS' if t['passed'] else 'MISS'}  {t['name']}: {t['measured']:.2f} {t['unit']} "
              f"({'at least' if t.get('at_least') else 'limit'} {t['limit']:g})")
    for label, rep in (m.get("sweeps") or {}).get("reports", {}).items():
        checks = rep.checks()
        print(f"  {'PASS' if rep.passed else 'MISS'}  correspondence sweeps, {label}: "
              f"{sum(c.passed for c in checks)} of {len(checks)} targets met")
    return 0

"""`embody train vae|mapper|baseline|default` (arguments in app.learning.commands).

`default` runs the whole chain that makes models/default.safetensors: the VAE on the robot dataset (or a given
one), the profile-1 operator pairs of the method's demonstrations encoded by it, then the mapper and the direct
baseline; `--paper` trains the paper's configuration. `mapper` and `baseline` retrain one network of a bundle.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from app.core.paths import data_dir, models_dir
from app.learning import operator_dataset as od
from app.learning.bundle import load_bundle, new_bundle, save_bundle
from app.learning.dataset_io import fingerprint, same_dataset
from app.learning.features import human_features
from app.learning.input_ranges import of_metadata as ranges_of_metadata
from app.learning.mapper import DirectBaseline, LatentMapper, MapperConfig, baseline_config
from app.learning.robot_dataset import (
    default_path,
    generate_robot_dataset,
    load_robot_dataset,
    save_robot_dataset,
)
from app.learning.training.loop import Dist, brief, distributed
from app.learning.training.mapper import (
    METHODS,
    MapperMethod,
    MapperTraining,
    PairArrays,
    as_pairs,
    baseline_joint_mae_deg,
    pipeline_joint_mae_deg,
    train_baseline,
    train_mapper,
    trained_ranges,
)
from app.learning.training.vae import VAETraining, train_vae
from app.learning.vae import GRUVAE, encode_means
from app.operator.actions import ACTION_SETS, DEFAULT_ACTION_SET


def _threads(args: argparse.Namespace) -> None:
    n = getattr(args, "threads", 0) or os.cpu_count() or 1
    torch.set_num_threads(max(1, n // max(1, int(os.environ.get("WORLD_SIZE", "1")))))


def _robot_dataset(path: str | None) -> Any:
    """The robot dataset at `path` (default file), generated and saved first when the default is missing."""
    if path is None and not default_path().exists():
        print(f"{default_path()} is missing: generating it (embody dataset robot)")
        arrays, meta = generate_robot_dataset(progress=True)
        save_robot_dataset(arrays, meta)
    return load_robot_dataset(path)


def _vae_schedule(args: argparse.Namespace, n_windows: int) -> VAETraining:
    t = VAETraining.paper(n_windows) if args.paper_schedule else VAETraining()
    if args.no_anneal:
        t = replace(t, anneal=False)
    if args.steps:
        t = replace(t, steps=args.steps)
    if args.batch_size:
        t = replace(t, batch=args.batch_size)
    return t


def _method(args: argparse.Namespace) -> MapperMethod:
    return METHODS["paper" if getattr(args, "paper", False) else "default"]


def _mapper_schedule(args: argparse.Namespace) -> MapperTraining:
    t = MapperTraining.paper() if args.paper_schedule else _method(args).training
    return replace(t, batch=args.batch_size) if args.batch_size else t


def _operator_pairs(path: str | None, vae: GRUVAE, seed: int, *, rebuild: bool = False,
                    save: bool = True, actions: str = "extended") -> tuple[Any, str]:
    """(pairs, content hash): the given operator pairs file, else the profile-1 pairs of the demonstration set
    `actions` (data/operator_profile1.safetensors for the default set, ..._<set>.safetensors otherwise); built
    and saved there when missing or when `rebuild` (the default chain: its latents must come from the VAE just
    trained). Trainers recompute latents with their own VAE either way."""
    default = od.default_path(1)
    file = Path(path) if path else (default if actions == DEFAULT_ACTION_SET
                                    else default.with_name(f"{default.stem}_{actions}{default.suffix}"))
    if file.exists() and not rebuild:
        ds = od.load_operator_dataset(file)
    else:
        if path and not file.exists():
            raise FileNotFoundError(f"{file}: no such operator pairs file")
        print(f"building the profile-1 operator pairs of the {actions!r} demonstrations")
        ds = od.build_operator_dataset(profile=1, vae=vae, seed=seed, actions=ACTION_SETS[actions])
        if save:
            od.save_operator_dataset(ds, file)
            print(f"wrote {file}")
    return ds, str(getattr(ds, "content_hash", ""))


def _pair_metrics(vae: GRUVAE, mapper: LatentMapper | None, baseline: DirectBaseline | None,
                  pairs: PairArrays) -> dict[str, Any]:
    """Joint MAE (deg) of the pipeline and the baseline on the pairs' test split (val when there is none)."""
    code = 2 if pairs.split is not None and np.any(pairs.split == 2) else 1
    if pairs.split is None or not np.any(pairs.split == code):
        return {}
    m = pairs.split == code
    out: dict[str, Any] = {"split": "test" if code == 2 else "val", "pairs": int(m.sum())}
    if mapper is not None:
        j = pipeline_joint_mae_deg(vae, mapper, pairs.angles[m], pairs.windows[m])
        z = encode_means(vae, pairs.windows[m])
        with torch.no_grad():
            z_hat = mapper(torch.from_numpy(human_features(pairs.angles[m]).astype(np.float32))).numpy()
        out.update(mapper_latent_mae=float(np.abs(z_hat - z).mean()), pipeline_joint_mae_deg=float(j.mean()),
                   pipeline_joint_mae_deg_per_joint=[round(float(v), 4) for v in j])
    if baseline is not None:
        b = baseline_joint_mae_deg(baseline, pairs.angles[m], pairs.windows[m])
        out.update(baseline_joint_mae_deg=float(b.mean()),
                   baseline_joint_mae_deg_per_joint=[round(float(v), 4) for v in b])
    return out


def _vae_metrics(info: dict[str, Any]) -> dict[str, Any]:
    keys = ("test_joint_mae_deg", "test_mae_deg", "test_worst_deg", "test_step0_joint_mae_deg", "seconds")
    return {f"vae_{k}": info[k] for k in keys if k in info}


def _save(bundle: Any, out: Path, d: Dist) -> None:
    if d.main:
        save_bundle(bundle, out, overwrite=True)
        print(f"wrote {out} (bundle {bundle.id})")


def _print_vae(info: dict[str, Any]) -> None:
    if "test_joint_mae_deg" in info:
        joints = ", ".join(f"J{i + 1} {v:.2f}" for i, v in enumerate(info["test_joint_mae_deg"]))
        print(f"VAE test reconstruction MAE (deg): {joints}; mean {info['test_mae_deg']:.3f}, "
              f"worst {info['test_worst_deg']:.3f}; trained in {info['seconds']:.0f} s")


def _mapper_config(vae: GRUVAE, method: MapperMethod) -> MapperConfig:
    return MapperConfig(outputs=vae.config.latent, dropout=method.dropout)


def _baseline_config(method: MapperMethod) -> MapperConfig:
    return replace(baseline_config(), dropout=method.dropout)


def _given_vae(path: str, robot_ds: Any) -> tuple[GRUVAE, dict[str, Any]]:
    """The VAE of a bundle written by `embody train vae` (its training record as the info), refused when it was
    trained on another robot dataset than the current one."""
    b = load_bundle(path)
    trained_on = str((b.metadata.get("dataset_hashes") or {}).get("robot"))
    recorded = (b.metadata.get("dataset_fingerprints") or {}).get("robot")
    if not same_dataset(robot_ds.arrays(), trained_on, recorded):
        raise ValueError(f"--vae {path}: trained on robot dataset {trained_on}, the current one is "
                         f"{robot_ds.content_hash}")
    info = dict((b.metadata.get("training") or {}).get("vae") or {})
    info.update((k[len("vae_"):], v) for k, v in (b.metadata.get("metrics") or {}).items() if k.startswith("vae_"))
    info.setdefault("seconds", 0.0)
    info["history"] = [info["final"]] if info.get("final") else []
    info["from"] = f"{path} (bundle {b.id})"
    return b.vae, info


def cli_main(args: argparse.Namespace) -> int:
    """`embody train vae|mapper|baseline|default` (arguments in app.learning.commands)."""
    _threads(args)
    d = distributed()
    cmd = args.train_command
    method = _method(args)
    if cmd in ("vae", "default"):
        robot_ds = _robot_dataset(args.dataset if cmd == "vae" else None)
        if cmd == "default" and getattr(args, "vae", None):
            vae, vinfo = _given_vae(args.vae, robot_ds)
        else:
            t = _vae_schedule(args, int((robot_ds.split == 0).sum()))
            vae, vinfo = train_vae(robot_ds, seed=args.seed, training=t, device=args.device)
        if d.main:
            _print_vae(vinfo)
        hashes = {"robot": robot_ds.content_hash}
        if cmd == "vae":
            bundle = new_bundle(vae, dataset_hashes=hashes, training={"vae": brief(vinfo)},
                                metrics=_vae_metrics(vinfo),
                                dataset_fingerprints={"robot": fingerprint(robot_ds.arrays())})
            _save(bundle, Path(args.out) if args.out else data_dir() / "vae.safetensors", d)
            return 0
        ds, digest = _operator_pairs(None, vae, args.seed, rebuild=True, save=d.main, actions=method.actions)
        pairs = as_pairs(ds)
        mt = _mapper_schedule(args)
        mapper, minfo = train_mapper(pairs, vae, _mapper_config(vae, method), seed=args.seed, steps=args.steps,
                                     training=mt, loss=method.loss, device=args.device)
        baseline, binfo = train_baseline(pairs, _baseline_config(method), seed=args.seed, steps=args.steps,
                                         training=mt, device=args.device)
        metrics = {**_vae_metrics(vinfo), **_pair_metrics(vae, mapper, baseline, pairs)}
        command = "embody train default" + (" --paper" if method.name == "paper" else "")
        fingerprints = {"robot": fingerprint(robot_ds.arrays()), "operator_profile1": fingerprint(ds.arrays())}
        bundle = new_bundle(vae, mapper, baseline, dataset_hashes={**hashes, "operator_profile1": digest},
                            dataset_fingerprints=fingerprints,
                            training={"vae": brief(vinfo), "mapper": brief(minfo), "baseline": brief(binfo),
                                      "method": asdict(method), "command": command, "seed": args.seed},
                            metrics=metrics, input_ranges=trained_ranges(pairs, args.seed))
        if d.main:
            print("pairs:", {k: v for k, v in metrics.items() if not k.startswith("vae_")})
        _save(bundle, Path(args.out) if args.out else models_dir() / "default.safetensors", d)
        return 0
    base_path = Path(args.bundle) if args.bundle else models_dir() / "default.safetensors"
    base = load_bundle(base_path)
    ds, digest = _operator_pairs(args.dataset, base.vae, args.seed, actions=method.actions)
    pairs = as_pairs(ds)
    mt = _mapper_schedule(args)
    mapper, baseline = base.mapper, base.baseline
    if cmd == "mapper":
        mapper, info = train_mapper(pairs, base.vae, _mapper_config(base.vae, method), seed=args.seed,
                                    steps=args.steps, training=mt, loss=method.loss, device=args.device)
    elif cmd == "baseline":
        baseline, info = train_baseline(pairs, _baseline_config(method), seed=args.seed, steps=args.steps,
                                        training=mt, device=args.device)
    else:
        raise SystemExit(f"unknown model {cmd!r}; models: vae, mapper, baseline, default")
    if d.main:
        print(f"{cmd}: trained in {info['seconds']:.1f} s; held-out joint MAE (deg): {info.get('val_joint_mae_deg')}")
    metrics = {**(base.metadata.get("metrics") or {}), **_pair_metrics(base.vae, mapper, baseline, pairs)}
    training = {**(base.metadata.get("training") or {}), cmd: brief(info)}
    hashes = {**(base.metadata.get("dataset_hashes") or {}), "operator_pairs": digest}
    ranges = trained_ranges(pairs, args.seed) if cmd == "mapper" else (
        ranges_of_metadata(base.metadata) if base.metadata.get("input_ranges") else None)
    bundle = new_bundle(base.vae, mapper, baseline, robot=base.robot, dataset_hashes=hashes, training=training,
                        metrics=metrics, parent=base.id, input_ranges=ranges)
    _save(bundle, Path(args.out) if args.out else models_dir() / f"{bundle.id}.safetensors", d)
    return 0

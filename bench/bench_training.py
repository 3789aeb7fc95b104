"""Training times: the GRU-VAE to the reconstruction target, and a mapper retrain on ~15,000 operator pairs.

    python -m bench --only training

VAE: the default fast schedule (app.learning.training.vae.VAETraining) on data/robot_trajectories.safetensors with one
torch thread (BENCH_THREADS=2 for two: on this shared 2-core machine a second thread waits for a busy core and
ran 5x slower than one); reported: per-joint test MAE (deg, both window steps and the command step 0) and the time at
which the validation error first met the target (mean <= 1.0 deg, worst joint <= 2.0 deg). Mapper: the default
schedule on data/operator_profile1.safetensors with 1 thread (what a retraining job gets), and the job's
fine-tune (3,000 steps from the base mapper, with the method's loss as a job runs it).
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np
import torch


def _vae_section(quick: bool) -> tuple[str, object]:
    from dataclasses import replace

    from app.learning.robot_dataset import load_robot_dataset
    from app.learning.training.vae import VAETraining, train_vae

    threads = int(os.environ.get("BENCH_THREADS", "1"))
    torch.set_num_threads(threads)
    ds = load_robot_dataset()
    t = VAETraining()
    if quick:
        t = replace(t, steps=1000)
    start = time.perf_counter()
    vae, info = train_vae(ds, training=t, seed=0, progress=False)
    wall = time.perf_counter() - start
    reached = next((row for row in info["history"]
                    if row.get("val_mae_deg", 99) <= 1.0 and row.get("val_worst_deg", 99) <= 2.0), None)
    reached0 = next((row for row in info["history"]
                     if row.get("val_step0_mae_deg", 99) <= 1.0 and row.get("val_step0_worst_deg", 99) <= 2.0), None)
    joints = " | ".join(f"{v:.2f}" for v in info["test_joint_mae_deg"])
    joints0 = " | ".join(f"{v:.2f}" for v in info["test_step0_joint_mae_deg"])
    mean0, worst0 = np.mean(info["test_step0_joint_mae_deg"]), np.max(info["test_step0_joint_mae_deg"])
    ok = info["test_mae_deg"] <= 1.0 and info["test_worst_deg"] <= 2.0
    ok0 = mean0 <= 1.0 and worst0 <= 2.0

    def when(row: dict | None, what: str) -> str:
        return (f"validation {what} first met the target at step {row['step']}, {row['seconds']:.0f} s"
                if row else f"validation {what} did not meet the target in this run")
    text = f"""### GRU-VAE training ({threads} thread{'s' if threads > 1 else ''})

{t.steps} steps at batch {t.batch} on {int((ds.split == 0).sum())} training windows ({ds.content_hash[:12]}):
{wall:.0f} s wall (budget 600 s); {when(reached0, 'command step 0')} (checked every {t.eval_every} steps);
{when(reached, 'both steps')}.

| test windows ({int((ds.split == 2).sum())}) | J1 | J2 | J3 | J4 | J5 | J6 | J7 | mean | worst |
|---|---|---|---|---|---|---|---|---|---|
| both steps (deg) | {joints} | {info['test_mae_deg']:.2f} | {info['test_worst_deg']:.2f} |
| command step 0 (deg) | {joints0} | {mean0:.2f} | {worst0:.2f} |

Reconstruction target (mean <= 1.0 deg, worst <= 2.0 deg): command step 0 **{'met' if ok0 else 'MISSED'}**;
both steps of the window **{'met' if ok else 'MISSED'}**{_by(info) if not ok else ''}. Why both steps stay near
1 deg: a window holds 14 degrees of freedom (7 positions, 7 velocities) and the latent has 10, so step 1 (the
robot 100 ms later, never sent as a command) carries the error; the loss weights step 0 by 1.5 and step 1 by
0.5 (with equal weights an earlier run measured both steps 1.06 / 2.16 deg, step 0 0.99 / 1.91 deg: not
measured here; docs/learning.md, the loss-variant table, names how).
"""
    return text, vae


def _by(info: dict) -> str:
    return (f" (mean by {max(0.0, info['test_mae_deg'] - 1.0):.2f} deg, worst joint by "
            f"{max(0.0, info['test_worst_deg'] - 2.0):.2f} deg)")


def _mapper_section(vae: object, quick: bool) -> str:
    from app.learning.mapper import MapperConfig
    from app.learning.operator_dataset import build_operator_dataset, default_path, load_operator_dataset
    from app.learning.training.mapper import METHODS, MapperTraining, as_pairs, train_mapper

    torch.set_num_threads(1)
    path = default_path(1)
    ds = load_operator_dataset(path) if path.exists() else build_operator_dataset(profile=1, seed=0, progress=False)
    pairs = as_pairs(ds)
    method = METHODS["default"]  # what `embody train default` trains
    t = replace(method.training, epochs=2 if quick else method.training.epochs, eval_every=10_000)
    start, cpu_start = time.perf_counter(), time.process_time()
    mapper, info = train_mapper(pairs, vae, MapperConfig(outputs=vae.config.latent, dropout=method.dropout),
                                training=t, loss=method.loss, seed=0, progress=False)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    ft = MapperTraining(lr=3e-4, lr_min=3e-5, eval_every=10_000)
    start = time.perf_counter()
    steps = 300 if quick else 3000
    train_mapper(pairs, vae, training=ft, steps=steps, init=mapper, seed=1, progress=False, loss=method.loss)
    ft_wall = time.perf_counter() - start
    n_steps = info["history"][-1]["step"]
    return f"""### Mapper retrain (1 thread)

{len(pairs.angles)} profile-1 pairs ({info['train_pairs']} train), the default method ({method.loss}):
{t.epochs} epochs = {n_steps} steps at batch {t.batch} in **{wall:.1f} s** ({cpu:.1f} s of CPU time) (budget 60 s: {'met' if wall <= 60 else 'MISSED'}); held-out joint MAE through the
decoder {np.mean(info['val_joint_mae_deg']):.2f} deg, latent MAE {info['val_latent_mae']:.3f}.
A retraining job's fine-tune ({steps} steps from the trained mapper): {ft_wall:.1f} s.
"""


def run(quick: bool = False) -> str:
    load = os.getloadavg()[0]
    vae_text, vae = _vae_section(quick)
    mapper_text = _mapper_section(vae, quick)
    return f"""## Training times

Command: `python -m bench --only training`{' --quick' if quick else ''}. 1-minute load average at the start:
{load:.1f} on this 2-core machine (shared with other work, so times are upper bounds).

{vae_text}
{mapper_text}"""


if __name__ == "__main__":
    print(run(quick=True))

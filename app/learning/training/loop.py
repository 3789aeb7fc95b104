"""The optimisation loop every trainer shares (`optimise`), and its distributed set-up.

It runs unchanged in one process or under `torchrun --nproc_per_node N` (DDP, gloo on CPU, NCCL on CUDA): when
torchrun's environment is present the process group is set up here, the model is wrapped in
DistributedDataParallel (which broadcasts rank 0's initial weights and averages gradients), each rank draws its
own share of every batch from its own seeded generator, and only rank 0 shows progress and writes files. Runs
are reproducible from the seed (for a fixed world size).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

Report = Callable[[dict[str, Any]], None]
ShouldStop = Callable[[], bool]


class Cancelled(Exception):
    """Training stopped because `should_stop()` returned True."""


@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def distributed() -> Dist:
    """Join torchrun's process group when its environment is set (WORLD_SIZE > 1); otherwise one process."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    if not dist.is_initialized():
        dist.init_process_group("gloo")  # gloo reduces CPU and CUDA tensors alike
    return Dist(dist.get_rank(), dist.get_world_size())


def torch_device(name: str) -> torch.device:
    """A torch device from `--device`; CUDA that is not there is a clear error, not a crash mid-run."""
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: CUDA is not available here (torch {torch.__version__}); use cpu")
    if dev.type == "cuda" and int(os.environ.get("WORLD_SIZE", "1")) > 1 and dev.index is None:
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))  # one GPU per torchrun rank
    return dev


def _wrap(model: nn.Module, d: Dist) -> nn.Module:
    if d.world <= 1:
        return model
    from torch.nn.parallel import DistributedDataParallel

    param = next(model.parameters())
    return DistributedDataParallel(model, device_ids=[param.device.index] if param.is_cuda else None)


def _lr_lambda(steps: int, warmup: int, lr: float, lr_min: float) -> Callable[[int], float]:
    def f(step: int) -> float:
        if warmup and step < warmup:
            return (step + 1) / warmup
        p = min(1.0, (step - warmup) / max(1, steps - warmup))
        return (lr_min + 0.5 * (lr - lr_min) * (1 + math.cos(math.pi * p))) / lr
    return f


def optimise(model: nn.Module, *, n: int, steps: int, batch: int, lr: float, lr_min: float, warmup: int,
             seed: int, loss_fn: Callable[[nn.Module, torch.Tensor, int], tuple[torch.Tensor, dict[str, float]]],
             eval_fn: Callable[[], dict[str, float]] | None, eval_every: int, desc: str,
             progress: bool, report: Report | None, should_stop: ShouldStop | None,
             progress_span: tuple[float, float] = (0.0, 1.0),
             weights: torch.Tensor | None = None) -> list[dict[str, float]]:
    """Adam with warm-up + cosine decay for `steps` steps of `batch` samples drawn from `n` (epoch shuffles),
    or, given `weights` (n,), drawn with replacement in proportion to them.

    Returns the history: one row per evaluation with step, loss (mean since the last row) and the eval metrics.
    """
    from tqdm import tqdm

    d = distributed()
    net = _wrap(model, d)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(steps, warmup, lr, lr_min))
    gen = torch.Generator().manual_seed(seed * 1009 + d.rank)
    per_rank = max(1, batch // d.world)
    order = torch.randperm(n, generator=gen)
    cursor = 0
    history: list[dict[str, float]] = []
    running, count = 0.0, 0
    bar = tqdm(total=steps, desc=desc, disable=not (progress and d.main), dynamic_ncols=True, leave=False)
    model.train()
    started = time.perf_counter()
    for step in range(steps):
        if should_stop is not None and should_stop():
            bar.close()
            raise Cancelled(f"{desc}: stopped at step {step} of {steps}")
        if weights is not None:
            idx = torch.multinomial(weights, per_rank, replacement=True, generator=gen)
        else:
            if cursor + per_rank > n:
                order, cursor = torch.randperm(n, generator=gen), 0
            idx = order[cursor:cursor + per_rank] if per_rank <= n else torch.randint(n, (per_rank,), generator=gen)
            cursor += per_rank
        loss, logs = loss_fn(net, idx, step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running += loss.item()
        count += 1
        last = step == steps - 1
        if (step + 1) % eval_every == 0 or last:
            row = {"step": step + 1, "seconds": time.perf_counter() - started, "loss": running / count, **logs}
            running, count = 0.0, 0
            if eval_fn is not None:
                model.eval()
                with torch.no_grad():
                    row.update(eval_fn())
                model.train()
            history.append(row)
            bar.set_postfix({k: f"{v:.4g}" for k, v in row.items() if k in ("loss", "val_loss", "val_mae_deg")})
            if report is not None and d.main:
                a, b = progress_span
                report({"progress": a + (b - a) * (step + 1) / steps, "step": step + 1, "loss": row["loss"],
                        "val_loss": row.get("val_loss")})
        bar.update(1)
    bar.close()
    model.eval()
    return history


def brief(info: dict[str, Any]) -> dict[str, Any]:
    """Training info without the full history (kept small in the bundle's metadata)."""
    out = {k: v for k, v in info.items() if k != "history"}
    out["final"] = info["history"][-1] if info.get("history") else {}
    return out

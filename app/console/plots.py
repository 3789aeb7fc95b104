"""uPlot charts in the GUI panel: the live server-side latency and a training job's losses."""

from __future__ import annotations

from typing import Any

import numpy as np


class LatencyPlot:
    """The last targets' server-side latency (receipt of the frame to the send), in microseconds."""

    def __init__(self, gui: Any, history: int = 300) -> None:
        import viser.uplot as up

        self.history = history
        self.handle = gui.add_uplot(
            data=(np.arange(2, dtype=float), np.zeros(2)),
            series=(up.Series(label="target"), up.Series(label="latency us", stroke="#d9480f", width=1.5)),
            scales={"x": up.Scale(time=False, auto=True), "y": up.Scale(auto=True)},
            legend=up.Legend(show=True), aspect=2.2)
        self._n = -1
        self._last: Any = None

    def set(self, latencies: Any) -> bool:
        values = list(latencies)[-self.history:]
        if len(values) < 2:
            return False
        last = values[-1]
        if len(values) == self._n and last == self._last:
            return False
        self._n, self._last = len(values), last
        y = np.asarray(values, dtype=float)
        self.handle.data = (np.arange(len(y), dtype=float) - len(y) + 1, y)
        return True


class LossPlot:
    """Training and validation loss per step of the job shown."""

    def __init__(self, gui: Any) -> None:
        import viser.uplot as up

        self.handle = gui.add_uplot(
            data=(np.arange(2, dtype=float), np.zeros(2), np.zeros(2)),
            series=(up.Series(label="step"), up.Series(label="loss", stroke="#1971c2", width=1.5),
                    up.Series(label="val loss", stroke="#2f9e44", width=1.5)),
            scales={"x": up.Scale(time=False, auto=True), "y": up.Scale(auto=True)},
            legend=up.Legend(show=True), aspect=2.2)
        self._key: Any = None

    def set(self, losses: list[dict[str, float]]) -> bool:
        """`losses`: [{"step", "loss", "val_loss"?}, ...] as TrainingJob.losses holds them."""
        if len(losses) < 2:
            return False
        key = (len(losses), losses[-1].get("step"))
        if key == self._key:
            return False
        self._key = key
        steps = np.array([float(x.get("step", i)) for i, x in enumerate(losses)])
        loss = np.array([float(x.get("loss", np.nan)) for x in losses])
        val = np.array([float(x.get("val_loss", np.nan)) for x in losses])
        # uPlot draws gaps where a value is missing (validation runs less often): carry the last one forward.
        for arr in (loss, val):
            mask = np.isnan(arr)
            if mask.all():
                arr[:] = 0.0
                continue
            idx = np.where(~mask, np.arange(len(arr)), 0)
            np.maximum.accumulate(idx, out=idx)
            arr[:] = arr[idx]
            arr[np.isnan(arr)] = arr[~np.isnan(arr)][0]
        self.handle.data = (steps, loss, val)
        return True

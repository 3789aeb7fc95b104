"""LeRobot datasets (format v3.0) from recordings: each teleoperation or demonstration recording one episode.

An episode is its recording resampled at a fixed rate (`fps`): frame k is at `t0 + k / fps`, where t0 is the
first moment both a robot target and an operator frame exist, up to the last moment both do; each frame holds
the newest message of each stream at or before its time (what a controller sampling at `fps` sees, and every
value in the dataset is a value in the recording). Times are the recording's log times (the server's clock).

| feature                | shape | from                                                                      |
|------------------------|-------|---------------------------------------------------------------------------|
| `observation.state`    | (dof) | the robot's measured joints, rad: a target's `q_measured`, else its `q`   |
| `action`               | (dof) | the sent target `q`, rad (after the safety filter)                        |
| `observation.operator` | (12)  | the operator frame's angles, deg (app.operator.angles order)              |
| `observation.tool`     | (7)   | the tool pose, `tool_measured` else `tool`: x, y, z (m, base), qw..qz     |

plus LeRobot's own `timestamp` (s from the episode's start), `frame_index`, `episode_index`, `index` and
`task_index`. Files, as LeRobot v3.0 lays them out:

    meta/info.json                              fps, robot type, features with their names, embody's metadata
    meta/stats.json                             min, max, mean, std, count, q01..q99 of every feature
    meta/tasks.parquet                          the tasks (index: the task text; column task_index)
    meta/episodes/chunk-000/file-000.parquet    one row per episode: length, indices, its stats
    data/chunk-000/file-000.parquet             every frame

The dataset is written into a temporary folder beside `out` and renamed into place at the end, so a failed
export leaves nothing in `out`; an `out` that exists and is not empty is refused (nothing is overwritten).
A recording that is empty, still being written or cut short by a crash, of another kind, or of another robot
than the dataset's is refused with an `ExportError` naming it, before anything is written (the rules every
export shares are in app.recording.export).
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from app import __version__
from app.core.paths import recordings_dir
from app.operator.angles import ANGLE_NAMES, N_ANGLES
from app.recording import topics
from app.recording.export import (
    ExportError,
    archive_folder,
    check_archive,
    check_names,
    check_out,
    check_recording,
    recording_robot,
    require_meta,
    resolve_recording,
    vector,
    write_folder,
)
from app.recording.store import read_messages
from app.robots.description import get_robot

CODEBASE_VERSION: Final = "v3.0"
DEFAULT_FPS: Final = 30
#: Kinds of recording that are episodes (a calibration recording is a set of takes for fitting one person).
EPISODE_KINDS: Final = ("teleop", "demonstration")
TOOL_NAMES: Final = ("x", "y", "z", "qw", "qx", "qy", "qz")
QUANTILES: Final = (0.01, 0.10, 0.50, 0.90, 0.99)
DATA_PATH: Final = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH: Final = "meta/episodes/chunk-000/file-000.parquet"
#: LeRobot's defaults for the chunking keys of info.json (every export here fits one file of each).
CHUNKS_SIZE: Final = 1000
DATA_FILES_SIZE_MB: Final = 100
VIDEO_FILES_SIZE_MB: Final = 200


@dataclass
class Episode:
    """One recording, resampled: row k of each array is frame k."""

    recording: str
    kind: str
    robot: str
    model_id: str | None
    task: str
    fps: int
    state: np.ndarray  # (N, dof) rad
    action: np.ndarray  # (N, dof) rad
    operator: np.ndarray  # (N, 12) deg
    tool: np.ndarray  # (N, 7)
    start_ns: int
    partial: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def length(self) -> int:
        return len(self.action)


def load_episode(path: str | Path, fps: int = DEFAULT_FPS, task: str | None = None, robot: str | None = None,
                 allow_partial: bool = False) -> Episode:
    """Read one recording and resample it at `fps`; ExportError says why a recording cannot be an episode."""
    path = Path(path)
    name = path.stem
    if fps < 1 or fps > 1000:
        raise ExportError(f"fps must be 1..1000, got {fps}")
    partial = check_recording(path, allow_partial)
    meta: dict[str, Any] | None = None
    targets: list[tuple[int, dict[str, Any]]] = []
    frames: list[tuple[int, dict[str, Any]]] = []
    for topic, log_ns, msg in read_messages(path, (topics.META, topics.ROBOT_TARGET, topics.OPERATOR_FRAME)):
        if topic == topics.META and meta is None:
            meta = msg
        elif topic == topics.ROBOT_TARGET:
            targets.append((log_ns, msg))
        elif topic == topics.OPERATOR_FRAME:
            frames.append((log_ns, msg))
    meta = require_meta(name, meta)
    kind = meta.get("kind")
    if kind not in EPISODE_KINDS:
        raise ExportError(f"{name}: a {kind!r} recording; only {' and '.join(EPISODE_KINDS)} recordings are "
                          "episodes")
    desc = recording_robot(name, meta, robot, "dataset")
    if not targets or not frames:
        raise ExportError(f"{name}: the recording is empty: {len(targets)} robot targets and {len(frames)} "
                          "operator frames (an episode needs both)")
    dof = desc.dof
    t_tgt = np.array([t for t, _ in targets], dtype=np.int64)
    t_frm = np.array([t for t, _ in frames], dtype=np.int64)
    if np.any(np.diff(t_tgt) < 0) or np.any(np.diff(t_frm) < 0):
        order_t, order_f = np.argsort(t_tgt, kind="stable"), np.argsort(t_frm, kind="stable")
        targets, frames = [targets[i] for i in order_t], [frames[i] for i in order_f]
        t_tgt, t_frm = t_tgt[order_t], t_frm[order_f]
    start = int(max(t_tgt[0], t_frm[0]))
    end = int(min(t_tgt[-1], t_frm[-1]))
    if end < start:
        raise ExportError(f"{name}: its robot targets and operator frames do not overlap in time")
    n = (end - start) * fps // 1_000_000_000 + 1
    at = start + (np.arange(n, dtype=np.int64) * 1_000_000_000) // fps
    it = np.searchsorted(t_tgt, at, side="right") - 1
    jf = np.searchsorted(t_frm, at, side="right") - 1
    action = np.empty((n, dof))
    state = np.empty((n, dof))
    tool = np.empty((n, 7))
    operator = np.empty((n, N_ANGLES))
    for k, i in enumerate(it):
        msg = targets[i][1]
        where = f"{name}: {topics.ROBOT_TARGET} message {i}"
        action[k] = vector(msg.get("q"), dof, where, "q")
        measured = msg.get("q_measured")
        state[k] = action[k] if measured is None else vector(measured, dof, where, "q_measured")
        key = "tool_measured" if isinstance(msg.get("tool_measured"), dict) else "tool"
        pose = msg.get(key) if isinstance(msg.get(key), dict) else {}
        tool[k, :3] = vector(pose.get("xyz"), 3, where, f"{key}.xyz")
        tool[k, 3:] = vector(pose.get("quat_wxyz"), 4, where, f"{key}.quat_wxyz")
    for k, j in enumerate(jf):
        operator[k] = vector(frames[j][1].get("angles"), N_ANGLES, f"{name}: {topics.OPERATOR_FRAME} message {j}",
                              "angles")
    if task is None:
        task = f"demonstration: {meta['action']}" if kind == "demonstration" and meta.get("action") else (
            "teleoperation" if kind == "teleop" else "demonstration")
    return Episode(recording=name, kind=kind, robot=desc.name, model_id=meta.get("model_id"), task=task, fps=fps,
                   state=state, action=action, operator=operator, tool=tool, start_ns=start, partial=partial)


# -- statistics -----------------------------------------------------------------------------------------------
def feature_stats(values: np.ndarray) -> dict[str, list[float] | list[int]]:
    """LeRobot's per-feature statistics of (N, d) values: min, max, mean, std, count and quantiles, per column."""
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    out: dict[str, Any] = {"min": v.min(axis=0).tolist(), "max": v.max(axis=0).tolist(),
                           "mean": v.mean(axis=0).tolist(), "std": v.std(axis=0).tolist(), "count": [len(v)]}
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(v, q, axis=0).tolist()
    return out


# -- the dataset ------------------------------------------------------------------------------------------------
def _features(dof_names: Sequence[str]) -> dict[str, dict[str, Any]]:
    dof = len(dof_names)
    return {
        "observation.state": {"dtype": "float32", "shape": [dof], "names": list(dof_names)},
        "action": {"dtype": "float32", "shape": [dof], "names": list(dof_names)},
        "observation.operator": {"dtype": "float32", "shape": [N_ANGLES], "names": list(ANGLE_NAMES)},
        "observation.tool": {"dtype": "float32", "shape": [7], "names": list(TOOL_NAMES)},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


VECTOR_KEYS: Final = ("observation.state", "action", "observation.operator", "observation.tool")


def _columns(ep: Episode, episode_index: int, first_index: int, task_index: int) -> dict[str, np.ndarray]:
    n = ep.length
    f32 = np.float32  # as stored, so the statistics describe the stored values
    return {"observation.state": ep.state.astype(f32), "action": ep.action.astype(f32),
            "observation.operator": ep.operator.astype(f32), "observation.tool": ep.tool.astype(f32),
            "timestamp": (np.arange(n, dtype=np.float64) / ep.fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, episode_index, dtype=np.int64),
            "index": np.arange(first_index, first_index + n, dtype=np.int64),
            "task_index": np.full(n, task_index, dtype=np.int64)}


def _table(columns: dict[str, np.ndarray]):
    import pyarrow as pa

    arrays, names = [], []
    for key, values in columns.items():
        if key in VECTOR_KEYS:
            flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).ravel(), type=pa.float32())
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, values.shape[1]))
        else:
            arrays.append(pa.array(values))
        names.append(key)
    return pa.Table.from_arrays(arrays, names=names)


def _tasks_table(tasks: list[str]):
    """meta/tasks.parquet as pandas writes it: the task text as the (unnamed) index, column task_index."""
    import pyarrow as pa

    pandas_meta = {"index_columns": ["__index_level_0__"],
                   "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                       "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    table = pa.table({"task_index": pa.array(range(len(tasks)), type=pa.int64()),
                      "__index_level_0__": pa.array(tasks, type=pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _episodes_table(rows: list[dict[str, Any]]):
    import pyarrow as pa

    keys = list(rows[0])
    columns = {}
    for key in keys:
        values = [r[key] for r in rows]
        if key.startswith("stats/"):
            inner = pa.int64() if key.endswith("/count") else pa.float64()
            columns[key] = pa.array(values, type=pa.list_(inner))
        else:
            columns[key] = pa.array(values)
    return pa.table(columns)


def export_lerobot(recordings: Sequence[str | Path], out: str | Path, fps: int = DEFAULT_FPS,
                   task: str | None = None, robot: str | None = None, allow_partial: bool = False) -> dict[str, Any]:
    """Write the recordings (MCAP paths) as one LeRobot v3.0 dataset at `out`; returns its summary."""
    import pyarrow.parquet as pq

    out = Path(out)
    if not recordings:
        raise ExportError("no recordings to export")
    check_out(out)
    episodes: list[Episode] = []
    for path in recordings:
        ep = load_episode(path, fps=fps, task=task, robot=robot, allow_partial=allow_partial)
        robot = ep.robot
        episodes.append(ep)
    desc = get_robot(str(robot))
    names = [e.recording for e in episodes]
    check_names(names)
    tasks: list[str] = []
    for ep in episodes:
        if ep.task not in tasks:
            tasks.append(ep.task)

    features = _features(desc.joint_names)
    columns: dict[str, list[np.ndarray]] = {k: [] for k in features}
    rows: list[dict[str, Any]] = []
    first = 0
    for e, ep in enumerate(episodes):
        cols = _columns(ep, e, first, tasks.index(ep.task))
        for k, v in cols.items():
            columns[k].append(v)
        row: dict[str, Any] = {
            "episode_index": e, "tasks": [ep.task], "length": ep.length,
            "data/chunk_index": 0, "data/file_index": 0,
            "dataset_from_index": first, "dataset_to_index": first + ep.length,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            "embody/recording": ep.recording, "embody/kind": ep.kind, "embody/model_id": ep.model_id or "",
            "embody/start_ns": ep.start_ns, "embody/partial": ep.partial,
        }
        for k, v in cols.items():
            for stat, value in feature_stats(v).items():
                row[f"stats/{k}/{stat}"] = value
        rows.append(row)
        first += ep.length
    merged = {k: np.concatenate(v) for k, v in columns.items()}
    stats = {k: feature_stats(v) for k, v in merged.items()}
    bundle_ids = sorted({ep.model_id for ep in episodes if ep.model_id})
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": desc.name, "total_episodes": len(episodes),
        "total_frames": first, "total_tasks": len(tasks), "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_MB, "video_files_size_in_mb": VIDEO_FILES_SIZE_MB, "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH, "video_path": None,
        "features": features,
        "embody": {"version": __version__, "bundle_ids": bundle_ids, "recordings": names,
                   "resampling": "each frame holds the newest message at or before its time"},
    }

    def fill(tmp: Path) -> None:
        (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        (tmp / "data" / "chunk-000").mkdir(parents=True)
        pq.write_table(_table(merged), tmp / DATA_PATH.format(chunk_index=0, file_index=0))
        pq.write_table(_episodes_table(rows), tmp / EPISODES_PATH)
        pq.write_table(_tasks_table(tasks), tmp / "meta" / "tasks.parquet")
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=2) + "\n")
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")

    write_folder(out, fill)
    return {"out": str(out), "fps": fps, "robot_type": desc.name, "episodes": len(episodes), "frames": first,
            "tasks": tasks, "bundle_ids": bundle_ids,
            "per_episode": [{"recording": ep.recording, "frames": ep.length, "task": ep.task, "partial": ep.partial}
                            for ep in episodes]}


def cli_main(args: Any) -> int:
    """Handler of `embody export lerobot` (argparse declared in app/recording/commands.py)."""
    import sys

    directory = Path(args.recordings_dir) if args.recordings_dir else recordings_dir()
    try:
        paths = [resolve_recording(r, directory) for r in args.recordings]
        summary = export_lerobot(paths, args.out, fps=args.fps, task=args.task, robot=args.robot,
                                 allow_partial=args.allow_partial)
    except ExportError as exc:
        print(f"embody export lerobot: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"embody export lerobot: {exc.strerror or exc}: {exc.filename or args.out}", file=sys.stderr)
        return 2
    for ep in summary["per_episode"]:
        print(f"episode {ep['recording']}: {ep['frames']} frames, task {ep['task']!r}"
              + (" (partial: cut by a crash)" if ep["partial"] else ""))
    print(f"wrote {summary['out']}: {summary['episodes']} episodes, {summary['frames']} frames at {summary['fps']} "
          f"fps, robot {summary['robot_type']}")
    return 0


def export_archive(recordings: Sequence[str | Path], name: str, archive: str = "zip", **options: Any
                   ) -> tuple[bytes, str]:
    """The dataset as an archive holding one folder `name/`: (its bytes, its file name). `options` are those of
    `export_lerobot`; everything is written in a temporary folder that is removed afterwards."""
    check_archive(archive)
    with tempfile.TemporaryDirectory(prefix="embody-export-") as tmp:
        root = Path(tmp) / name
        export_lerobot(recordings, root, **options)
        return archive_folder(root, name, archive), f"{name}.{archive}"

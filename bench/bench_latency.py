"""End-to-end loopback latency: frame sent on /ws/operator -> target received on /ws/robot.

One client sends at 200 Hz for 20 s and at 1 kHz for 10 s, against the service (`embody serve --no-viser` in
its own process: as it ships, without its prewarm (`EMBODY_PREWARM=false`), on asyncio's event loop instead of uvloop (`EMBODY_EVENT_LOOP=asyncio`), with
collision checking off (`EMBODY_COLLISION=false`), with `--busy-poll`, with `--busy-poll --cpu N`, and on the
physics arm, `--driver mujoco`) and, side by side in the same run, against a bare websockets relay
(bench/relay.py: receive, forward, nothing else, on asyncio's loop and on uvloop), the floor of this machine and
stack. Then again at 200 Hz while a mapper retrain runs (each service arm),
the server-side `latency_us`, the One Euro smoothing cost, and the throughput (frames per second, sent as
fast as the server answers). `python -m bench --only latency` (`--quick`: 5 s per run).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from app.teleop.busy_poll import HOLD_S

ROOT = Path(__file__).resolve().parents[1]
NEUTRAL = [0.0, 0.0, 0.0, 10.0, 0.0, 80.0, 5.0, 10.0, 70.0, 0.0, 0.0, 0.0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return
        time.sleep(0.1)
    raise TimeoutError("server did not start")


@contextlib.contextmanager
def _serving(args: list[str], port: int, env: dict | None = None):
    """Run `python ARGS` from the repository root until the block ends; yields once `port` accepts."""
    proc = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        _wait_port(port, proc)
        yield port
    finally:
        proc.terminate()
        proc.wait(10)


@contextlib.contextmanager
def service(extra: list[str] | None = None, env: dict | None = None, viser: bool = False):
    port = _free_port()
    with tempfile.TemporaryDirectory(prefix="embody-bench-") as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "models").mkdir()
        (tmp / "models" / "default.safetensors").write_bytes(
            (ROOT / "models" / "default.safetensors").read_bytes())
        # The flood limit (2,000 frames/s) would refuse the throughput run's frames: lift it for the benchmark.
        environ = {**os.environ, "EMBODY_MODELS_DIR": str(tmp / "models"), "EMBODY_RECORDINGS_DIR": str(tmp),
                   "OMP_NUM_THREADS": "1", "EMBODY_MAX_FRAME_RATE_HZ": "1000000", **(env or {})}
        scene = ["--viser-port", str(_free_port())] if viser else ["--no-viser"]
        args = ["-m", "app.cli", "serve", *scene, "--port", str(port), "--log-level", "warning", *(extra or [])]
        with _serving(args, port, environ):
            yield port


@contextlib.contextmanager
def relay(compression: bool = False, uvloop: bool = False):
    port = _free_port()
    with _serving(["-m", "bench.relay", "--port", str(port), *(["--compression"] if compression else []),
                   *(["--uvloop"] if uvloop else [])], port):
        yield port


def _angles(seq: int, rate: float) -> list[float]:
    t = seq / rate
    a = list(NEUTRAL)
    a[3] += 20 * np.sin(0.7 * t)
    a[5] += 25 * np.sin(0.5 * t)
    a[8] += 20 * np.sin(0.9 * t)
    return [round(float(x), 3) for x in a]


async def measure(port: int, rate_hz: float, seconds: float) -> dict:
    """Send at `rate_hz` for `seconds`; return latency stats (ms) and server-side latency_us."""
    import websockets

    n = int(rate_hz * seconds)
    frames = [json.dumps({"type": "frame", "seq": i, "angles": _angles(i, rate_hz)}) for i in range(n)]
    sent_at = np.zeros(n)
    got_at = np.full(n, np.nan)
    server_us = np.full(n, np.nan)
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot", max_queue=None) as robot, \
            websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
        await asyncio.sleep(0.3)
        done = asyncio.Event()

        async def receive() -> None:
            count = 0
            async for text in robot:
                t = time.perf_counter()
                msg = json.loads(text)
                seq = msg.get("seq")
                if msg.get("type") in ("target", "frame") and isinstance(seq, int) and 0 <= seq < n:
                    if np.isnan(got_at[seq]):
                        got_at[seq] = t
                        server_us[seq] = msg.get("latency_us", np.nan)
                        count += 1
                        if count == n:
                            done.set()
                            return

        async def drain_operator() -> None:
            async for _ in op:
                pass

        rx = asyncio.create_task(receive())
        drain = asyncio.create_task(drain_operator())
        start = time.perf_counter() + 0.05
        period = 1.0 / rate_hz
        for i in range(n):
            # Sleep (never spin: the receiving task shares this loop) until the frame is due; a late frame goes
            # at once, and its latency is measured from when it was actually sent.
            delay = start + i * period - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            sent_at[i] = time.perf_counter()
            await op.send(frames[i])
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(done.wait(), 3.0)
        rx.cancel()
        drain.cancel()
    return _stats([(got_at - sent_at) * 1000.0], [server_us])


def _stats(latencies_ms: list[np.ndarray], server_us: list[np.ndarray]) -> dict:
    """Pooled statistics of one or more runs (each run's frames: latency in ms, NaN = never received)."""
    lat = np.concatenate(latencies_ms)
    srv = np.concatenate(server_us)
    ok = ~np.isnan(lat)
    has_srv = np.isfinite(srv).any()
    return {"n": int(lat.size), "lost": int((~ok).sum()), "p50": float(np.median(lat[ok])),
            "p99": float(np.percentile(lat[ok], 99)), "max": float(lat[ok].max()),
            "server_p50_us": float(np.nanmedian(srv)) if has_srv else float("nan"),
            "server_p99_us": float(np.nanpercentile(srv, 99)) if has_srv else float("nan"),
            "run_p50s": [float(np.nanmedian(x)) for x in latencies_ms], "_lat": latencies_ms, "_srv": server_us}


def _pool(runs: list[dict]) -> dict:
    return _stats([x for r in runs for x in r["_lat"]], [x for r in runs for x in r["_srv"]])


async def throughput(port: int, n: int = 5000) -> float:
    """Frames per second with a window of 32 frames in flight (send as fast as targets come back)."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/robot", max_queue=None) as robot, \
            websockets.connect(f"ws://127.0.0.1:{port}/ws/operator") as op:
        await asyncio.sleep(0.3)
        frames = [json.dumps({"type": "frame", "seq": i, "angles": _angles(i, 1000.0)}) for i in range(n)]
        window = asyncio.Semaphore(32)
        received = 0
        done = asyncio.Event()

        async def answered(ws, marker: str) -> None:  # a target, or a refusal, frees a place in the window
            nonlocal received
            async for text in ws:
                if marker in text:
                    received += 1
                    window.release()
                    if received == n:
                        done.set()
                        return

        rx = asyncio.create_task(answered(robot, '"target"'))
        rf = asyncio.create_task(answered(op, '"error"'))
        t0 = time.perf_counter()
        for text in frames:
            await window.acquire()
            await op.send(text)
        await asyncio.wait_for(done.wait(), 60)
        elapsed = time.perf_counter() - t0
        rx.cancel()
        rf.cancel()
    return n / elapsed


def _row(label: str, r: dict) -> str:
    runs = " / ".join(f"{x:.3f}" for x in r["run_p50s"])
    return (f"| {label} | {r['n']} | {r['lost']} | {r['p50']:.3f} | {r['p99']:.3f} | {r['max']:.2f} | {runs} | "
            f"{r['server_p50_us']:.0f} | {r['server_p99_us']:.0f} |")


def _start_retrain(port: int) -> str:
    import httpx

    r = httpx.post(f"http://127.0.0.1:{port}/api/training", json={"kind": "mapper", "steps": 200_000}, timeout=10)
    r.raise_for_status()
    return r.json()["id"]


ROUNDS = 3  # the relay and the service alternate, so a change in the machine's load hits both alike


def run(quick: bool = False) -> str:
    s200, s1k = (5.0, 5.0) if quick else (20.0, 10.0)  # in all, per configuration, split into ROUNDS runs
    # each configuration measured on its own after the rounds, and with a retrain running (200 Hz)
    single, train_s = (2.5, 5.0 / 3) if quick else (15.0, 10.0)
    rows = []
    results = {}
    load_start = os.getloadavg()[0]
    # the default service (collision checking on), the same with it off, --busy-poll, --busy-poll --cpu N,
    # --driver mujoco
    arms = ("svc", "nopre", "aio", "nocol", "busy", "pin", "phys")
    runs: dict[str, list[dict]] = {f"{k}{rate}": [] for k in ("relay", "relayuv", *arms) for rate in ("200", "1k")}
    busy_env = {"EMBODY_BUSY_POLL": "true"}
    pin_cpu = max(os.sched_getaffinity(0))  # the last CPU: the scheduler puts the client on the others
    pin_env = {**busy_env, "EMBODY_CPU": str(pin_cpu)}
    phys_env = {"EMBODY_DRIVER": "mujoco"}  # the physics arm's 1 kHz thread beside the control path
    nocol_env = {"EMBODY_COLLISION": "false"}  # the safety filter without its collision and singularity guard
    aio_env = {"EMBODY_EVENT_LOOP": "asyncio"}  # asyncio's own event loop instead of uvloop
    nopre_env = {"EMBODY_PREWARM": "false"}  # no rehearsal of the hot path before each frame (app/teleop/prewarm.py)

    def after_busy() -> None:
        time.sleep(HOLD_S + 0.3)  # the busy-polling server spins for HOLD_S after its last frame: let it stop

    with relay() as rport, relay(uvloop=True) as uport, service() as sport, service(env=nopre_env) as wport, \
            service(env=aio_env) as aport, service(env=nocol_env) as nport, service(env=busy_env) as bport, service(env=pin_env) as pport, \
            service(env=phys_env) as mport:
        ports = {"svc": sport, "nopre": wport, "aio": aport, "nocol": nport, "busy": bport, "pin": pport, "phys": mport}
        for _ in range(ROUNDS):
            for rate, seconds, tag in ((200, s200, "200"), (1000, s1k, "1k")):
                runs["relay" + tag].append(asyncio.run(measure(rport, rate, seconds / ROUNDS)))
                runs["relayuv" + tag].append(asyncio.run(measure(uport, rate, seconds / ROUNDS)))
                for arm in arms:
                    runs[arm + tag].append(asyncio.run(measure(ports[arm], rate, seconds / ROUNDS)))
                    if arm in ("busy", "pin"):
                        after_busy()
        results.update({k: _pool(v) for k, v in runs.items()})
        results["fps"] = asyncio.run(throughput(sport, 2000 if quick else 5000))
        import httpx

        for arm in ("svc", "busy", "pin"):
            job = _start_retrain(ports[arm])
            time.sleep(3.0)  # let the training process get going
            results[arm + "200_train"] = asyncio.run(measure(ports[arm], 200, train_s))
            state = httpx.get(f"http://127.0.0.1:{ports[arm]}/api/training/{job}").json()
            poll = httpx.get(f"http://127.0.0.1:{ports[arm]}/api/health").json().get("busy_poll") or {}
            # on two CPUs or fewer the spin pauses while a job runs (app/teleop/busy_poll.py): say so
            paused = ", the spin paused" if poll.get("paused") else ""
            results[arm + "200_train_state"] = f"{state['state']}, step {state['step']}{paused}"
            httpx.delete(f"http://127.0.0.1:{ports[arm]}/api/training/{job}")
            after_busy()
    with relay(compression=True) as rport, service(env={"EMBODY_WS_COMPRESSION": "true"}) as sport:
        zipped = {"relay": [], "svc": []}
        for _ in range(ROUNDS):
            zipped["relay"].append(asyncio.run(measure(rport, 200, s200 / ROUNDS / 3)))
            zipped["svc"].append(asyncio.run(measure(sport, 200, s200 / ROUNDS / 3)))
        results["relay200_deflate"], results["svc200_deflate"] = _pool(zipped["relay"]), _pool(zipped["svc"])
    with service(["--smoothing", "one_euro"]) as sport:
        results["svc200_euro"] = asyncio.run(measure(sport, 200, single))
    with service(viser=True) as sport:
        results["svc200_viser"] = asyncio.run(measure(sport, 200, single))
    with service(viser=True, env=busy_env) as sport:
        results["busy200_viser"] = asyncio.run(measure(sport, 200, single))
    rows.append(_row("relay (floor), 200 Hz", results["relay200"]))
    rows.append(_row("relay on uvloop, 200 Hz", results["relayuv200"]))
    rows.append(_row("service, 200 Hz", results["svc200"]))
    rows.append(_row("service, no prewarm (EMBODY_PREWARM=false), 200 Hz", results["nopre200"]))
    rows.append(_row("service on asyncio's loop (EMBODY_EVENT_LOOP=asyncio), 200 Hz", results["aio200"]))
    rows.append(_row("service, collision checking off (EMBODY_COLLISION=false), 200 Hz", results["nocol200"]))
    rows.append(_row("relay (floor), 1 kHz", results["relay1k"]))
    rows.append(_row("relay on uvloop, 1 kHz", results["relayuv1k"]))
    rows.append(_row("service, 1 kHz", results["svc1k"]))
    rows.append(_row("service, no prewarm (EMBODY_PREWARM=false), 1 kHz", results["nopre1k"]))
    rows.append(_row("service on asyncio's loop (EMBODY_EVENT_LOOP=asyncio), 1 kHz", results["aio1k"]))
    rows.append(_row("service, collision checking off (EMBODY_COLLISION=false), 1 kHz", results["nocol1k"]))
    rows.append(_row("service --busy-poll, 200 Hz", results["busy200"]))
    rows.append(_row("service --busy-poll, 1 kHz", results["busy1k"]))
    rows.append(_row(f"service --busy-poll --cpu {pin_cpu}, 200 Hz", results["pin200"]))
    rows.append(_row(f"service --busy-poll --cpu {pin_cpu}, 1 kHz", results["pin1k"]))
    rows.append(_row("service --driver mujoco (physics arm), 200 Hz", results["phys200"]))
    rows.append(_row("service --driver mujoco (physics arm), 1 kHz", results["phys1k"]))
    rows.append(_row("service, 200 Hz, retrain running", results["svc200_train"]))
    rows.append(_row("service --busy-poll, 200 Hz, retrain running", results["busy200_train"]))
    rows.append(_row(f"service --busy-poll --cpu {pin_cpu}, 200 Hz, retrain running", results["pin200_train"]))
    rows.append(_row("relay with permessage-deflate, 200 Hz", results["relay200_deflate"]))
    rows.append(_row("service with permessage-deflate (EMBODY_WS_COMPRESSION=true), 200 Hz",
                     results["svc200_deflate"]))
    rows.append(_row("service, 200 Hz, One Euro smoothing", results["svc200_euro"]))
    rows.append(_row("service + Viser scene (30 Hz render, no browser), 200 Hz", results["svc200_viser"]))
    rows.append(_row("service --busy-poll + Viser scene, 200 Hz", results["busy200_viser"]))
    collision_cost = {rate: (results["svc" + rate]["server_p50_us"] - results["nocol" + rate]["server_p50_us"],
                             results["svc" + rate]["p50"] - results["nocol" + rate]["p50"]) for rate in ("200", "1k")}
    prewarm_gain = {rate: (results["nopre" + rate]["server_p50_us"] - results["svc" + rate]["server_p50_us"],
                           results["nopre" + rate]["p50"] - results["svc" + rate]["p50"]) for rate in ("200", "1k")}
    euro = results["svc200_euro"]["server_p50_us"] - results["svc200"]["server_p50_us"]
    deflate = (results["svc200_deflate"]["p50"] - results["svc200"]["p50"],
               results["relay200_deflate"]["p50"] - results["relay200"]["p50"])

    def verdict(ok: bool) -> str:
        return "PASS" if ok else "MISS"

    def verdicts(name: str, key: str) -> list[str]:
        """The issue's targets for one configuration of the service (key: its rows' prefix)."""
        r200, r1k = results[key + "200"], results[key + "1k"]
        d200 = r200["p50"] - results["relay200"]["p50"]
        d1k = r1k["p50"] - results["relay1k"]["p50"]
        train = results.get(key + "200_train")  # no retrain run for the physics arm
        ratio = train["p99"] / r200["p99"] if train else float("nan")
        return [
            f"- {name}: 200 Hz p99 {r200['p99']:.3f} ms (target <= 2 ms): {verdict(r200['p99'] <= 2.0)}; 1 kHz "
            f"p99 {r1k['p99']:.3f} ms (<= 5 ms): {verdict(r1k['p99'] <= 5.0)}; frames lost: "
            f"{r200['lost'] + r1k['lost']} (target 0).",
            f"- {name}: p50 above the relay's {d200:.3f} ms at 200 Hz, {d1k:.3f} ms at 1 kHz (target <= 0.3 ms): "
            f"{verdict(d200 <= 0.3 and d1k <= 0.3)} (above the relay on uvloop: "
            f"{r200['p50'] - results['relayuv200']['p50']:.3f} / {r1k['p50'] - results['relayuv1k']['p50']:.3f} ms).",
            *([f"- {name}: 200 Hz p99 while a retrain runs ({results[key + '200_train_state']}): {ratio:.2f}x "
               f"idle (target <= 2x): {verdict(ratio <= 2.0)}."] if train else []),
            f"- {name}: server-side latency_us p50 {r200['server_p50_us']:.0f} us at 200 Hz, "
            f"{r1k['server_p50_us']:.0f} us at 1 kHz (target <= 150 us): {verdict(r200['server_p50_us'] <= 150)}.",
        ]

    lines = [
        "## End-to-end latency (frame sent -> target received, loopback)",
        "",
        "Command: `python -m bench --only latency`. Each client sends at a fixed rate and timestamps the target "
        "with the same seq on `/ws/robot`; the relay rows are a bare websockets relay (bench/relay.py) on "
        "asyncio's event loop (the floor the targets name), and the same relay on uvloop. The "
        "service runs as `embody serve --no-viser` in its own process unless the row says the scene is on, with "
        "collision checking on (its default) unless the row says it is off, on uvloop (its default where "
        "installed) unless the row says asyncio. "
        "Relay and service run side by side: both relays, the default service, the same without its prewarm, on "
        "asyncio's loop, with collision checking off, the service with `--busy-poll`, "
        f"with `--busy-poll --cpu {pin_cpu}` and with `--driver mujoco` (MujocoGen3 instead of SimGen3) all up, the client taking turns between them in {ROUNDS} rounds "
        f"(200 Hz, then 1 kHz, each round a third of the {s200:.3g} s / {s1k:.3g} s; after a busy-poll run a pause until it stops spinning); the first eighteen rows pool the "
        "rounds, and \"run p50s\" gives each round's own median; the rows after them run alone, 200 Hz for "
        f"{train_s:.3g} s with a retrain, {single:.3g} s otherwise (the deflate rounds {s200 / 3:.3g} s in all "
        "each). `latency_us` is the server's time from "
        "receipt of the frame to the target's hand-over to the subscribers' queues. Neither offers permessage-deflate "
        "unless a row says so (the service's default, `EMBODY_WS_COMPRESSION`).",
        f"Load average at the start: {load_start:.2f}.",
        "",
        "| run | frames | lost | p50 ms | p99 ms | max ms | run p50s ms | server p50 us | server p99 us |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "Targets, for the default service, for `--busy-poll` (app/teleop/busy_poll.py: the event loop spins "
        "while frames stream, one core busy) and for `--busy-poll --cpu N` (app/teleop/cpu_pin.py: the loop "
        "pinned to the last CPU, training on the others); the relay neither spins nor is pinned:",
        *verdicts("default", "svc"),
        *verdicts("no prewarm (EMBODY_PREWARM=false)", "nopre"),
        *verdicts("on asyncio's event loop (EMBODY_EVENT_LOOP=asyncio)", "aio"),
        *verdicts("--busy-poll", "busy"),
        *verdicts(f"--busy-poll --cpu {pin_cpu}", "pin"),
        *verdicts("--driver mujoco (the physics arm's 1 kHz thread running)", "phys"),
        *verdicts("collision checking off (EMBODY_COLLISION=false)", "nocol"),
        f"- Collision checking (on by default) costs {collision_cost['200'][0]:.0f} us server-side at p50 and "
        f"{collision_cost['200'][1]:.3f} ms end to end at 200 Hz ({collision_cost['1k'][0]:.0f} us, "
        f"{collision_cost['1k'][1]:.3f} ms at 1 kHz): the default service's rows beside the ones with it off, "
        "the same rounds.",
        f"- The prewarm (on by default; app/teleop/prewarm.py) takes {prewarm_gain['200'][0]:.0f} us off the "
        f"server-side p50 and {prewarm_gain['200'][1]:.3f} ms off the end-to-end p50 at 200 Hz "
        f"({prewarm_gain['1k'][0]:.0f} us, {prewarm_gain['1k'][1]:.3f} ms at 1 kHz, where it does not run: "
        "streams above 500 Hz are left alone): the default service's rows beside the ones without it, the same rounds.",
        f"- One Euro smoothing adds {euro:.1f} us server-side at p50 (plus its filter lag on the motion).",
        f"- permessage-deflate (off by default in both) adds {deflate[0]:.3f} ms at p50 to the service and "
        f"{deflate[1]:.3f} ms to the relay (its own rounds, beside each other): the service's messages are larger.",
        f"- Throughput: {results['fps']:.0f} frames/s with 32 frames in flight.",
    ]
    return "\n".join(lines)

"""The web process's side of the servo loop: its process started, fed, listened to, and restarted when it dies.

`ServoLink.start(make_start)` starts `python -m app.servo.process` (a fresh interpreter, like the scene's) with
its end of a socket pair (app/servo/channel.py), sends it `make_start()` and waits for `Ready`. From then on:

- `send_frame` and `send` put frames and commands on the channel (never waiting: the servo drains it every
  tick); `request` sends a command and awaits its `Reply`;
- what the loop sends back is read on the event loop (`add_reader`) and handed to `on_target`, `on_event`,
  `on_status` as it arrives;
- when the process ends (killed, crashed) its end of the pair closes: `on_down` is told, every pending request
  fails, and the link starts a new process after `RESTART_DELAYS_S` (what `make_start()` then says: the measured
  pose, the latched e-stop, the active model), which resumes only through a soft start from the measured pose.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import subprocess
import sys
from collections.abc import Callable
from typing import Any

from app.core.paths import ROOT
from app.servo import channel
from app.servo.channel import Channel, socket_pair, unpickle
from app.servo.messages import Event, Ready, Reply, Request, Start, Status, Stop, pack_frame

log = logging.getLogger("embody.servo")

READY_TIMEOUT_S = 180.0  # a first start compiles numba's kernels into its cache
REQUEST_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
RESTART_DELAYS_S = (0.2, 0.5, 1.0, 2.0, 5.0)


class ServoDown(RuntimeError):
    """The servo loop's process is not running (it is being restarted)."""


class ServoLink:
    def __init__(self, *, on_target: Callable[[bytes], None], on_event: Callable[[Event], None],
                 on_status: Callable[[Status], None], on_down: Callable[[str], None],
                 on_up: Callable[[Ready, bool], None], log_level: str = "info") -> None:
        self.on_target, self.on_event, self.on_status = on_target, on_event, on_status
        self.on_down, self.on_up = on_down, on_up
        self.log_level = log_level
        self.process: subprocess.Popen | None = None
        self.ready: Ready | None = None
        self.restarts = 0
        self.dropped_frames = 0
        self._ch: Channel | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future] = {}
        self._make_start: Callable[[], Start] | None = None
        self._stopping = False
        self._restart_task: asyncio.Task | None = None
        self._ready_future: asyncio.Future | None = None
        self._ever_ready = False  # a process that never got ready is a failed start, not one to restart

    @property
    def alive(self) -> bool:
        return self._ch is not None and not self._ch.closed and self.ready is not None

    # -- life cycle -------------------------------------------------------------------------------------------
    async def start(self, make_start: Callable[[], Start]) -> Ready:
        self._loop = asyncio.get_running_loop()
        self._make_start = make_start
        return await self._spawn()

    async def _spawn(self) -> Ready:
        assert self._loop is not None and self._make_start is not None
        ours, theirs = socket_pair()
        with theirs:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "app.servo.process", "--fd", str(theirs.fileno()),
                 "--log-level", self.log_level], pass_fds=[theirs.fileno()], cwd=ROOT)
        ch = self._ch = Channel(ours)
        self.ready = None
        self._ready_future = self._loop.create_future()
        self._loop.add_reader(ch.fileno(), self._readable, ch)
        ch.send(self._make_start())
        self._flush(ch)
        try:
            ready = await asyncio.wait_for(asyncio.shield(self._ready_future), READY_TIMEOUT_S)
        except TimeoutError:
            self._kill()
            raise ServoDown(f"the servo loop's process did not start within {READY_TIMEOUT_S:.0f} s") from None
        return ready

    async def stop(self) -> None:
        self._stopping = True
        if self._restart_task is not None:
            self._restart_task.cancel()
        ch, process = self._ch, self.process
        if ch is not None and not ch.closed:
            ch.send(Stop())
            ch.flush()
        if process is not None:
            try:
                await asyncio.wait_for(asyncio.to_thread(process.wait), STOP_TIMEOUT_S)
            except TimeoutError:
                process.kill()
        self._close_channel()

    def _kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
        self._close_channel()

    def _close_channel(self) -> None:
        ch, self._ch = self._ch, None
        if ch is not None:
            if self._loop is not None:
                with contextlib.suppress(Exception):
                    self._loop.remove_reader(ch.fileno())
                    self._loop.remove_writer(ch.fileno())
            ch.close()

    # -- sending ----------------------------------------------------------------------------------------------
    def send_frame(self, seq: int, t: float | None, angles: Any, recv_ns: int) -> bool:
        """False when the loop is not running or its channel is full (the frame is dropped)."""
        ch = self._ch
        if ch is None or ch.closed or self.ready is None:
            return False
        if not ch.send_raw(channel.FRAME, pack_frame(seq, recv_ns, t, angles)):
            self.dropped_frames += 1
            return False
        self._flush(ch)
        return True

    def send(self, message: Any) -> bool:
        """Send a command; False when the loop is not running. From another thread than the event loop's, the
        send is handed to the loop (and True means only that the loop runs)."""
        ch, loop = self._ch, self._loop
        if ch is None or ch.closed or self.ready is None:
            return False
        if loop is not None and not _on(loop):
            loop.call_soon_threadsafe(self.send, message)
            return True
        ok = ch.send(message)
        self._flush(ch)
        return ok

    async def request(self, make: Callable[[int], Request], timeout: float = REQUEST_TIMEOUT_S) -> None:
        """Send `make(id)` and wait for its reply; raises `ServoDown`, or `CommandFailed` with the loop's
        error."""
        assert self._loop is not None
        request_id = next(self._ids)
        future = self._loop.create_future()
        self._pending[request_id] = future
        try:
            if not self.send(make(request_id)):
                raise ServoDown("the servo loop is not running (it is being restarted): the robot holds")
            reply: Reply = await asyncio.wait_for(future, timeout)
        finally:
            self._pending.pop(request_id, None)
        if reply.error is not None:
            raise CommandFailed(reply.error, reply.kind)

    def _flush(self, ch: Channel) -> None:
        if not ch.flush() and self._loop is not None:  # the loop's buffer is full: send the rest when it drains
            self._loop.add_writer(ch.fileno(), self._writable, ch)

    def _writable(self, ch: Channel) -> None:
        if ch.flush() and self._loop is not None:
            self._loop.remove_writer(ch.fileno())

    # -- receiving --------------------------------------------------------------------------------------------
    def _readable(self, ch: Channel) -> None:
        for kind, payload in ch.receive():
            try:
                if kind == channel.TARGET:
                    self.on_target(payload)
                else:
                    self._message(unpickle(payload))
            except Exception:  # noqa: BLE001 - one bad message never stops the link
                log.exception("servo message failed")
        if ch.closed and ch is self._ch:
            self._lost()

    def _message(self, message: Any) -> None:
        if isinstance(message, Status):
            self.on_status(message)
        elif isinstance(message, Event):
            self.on_event(message)
        elif isinstance(message, Reply):
            future = self._pending.get(message.id)
            if future is not None and not future.done():
                future.set_result(message)
        elif isinstance(message, Ready):
            restarted = self.ready is None and self.restarts > 0
            self.ready = message
            self._ever_ready = True
            self.on_status(message.status)
            self.on_up(message, restarted)
            if self._ready_future is not None and not self._ready_future.done():
                self._ready_future.set_result(message)

    def _lost(self) -> None:
        code = self.process.poll() if self.process is not None else None
        self._close_channel()
        self.ready = None
        for future in self._pending.values():
            if not future.done():
                future.set_exception(ServoDown("the servo loop's process ended"))
        self._pending.clear()
        if self._ready_future is not None and not self._ready_future.done():
            self._ready_future.set_exception(ServoDown("the servo loop's process ended while starting"))
        if self._stopping or not self._ever_ready:
            return
        if self._restart_task is not None and not self._restart_task.done():
            return  # a restart that failed: its task tries again
        detail = f"the servo loop's process ended (exit {code}): the arm holds; restarting it"
        log.error(detail)
        self.on_down(detail)
        assert self._loop is not None
        self._restart_task = self._loop.create_task(self._restart(), name="embody-servo-restart")

    async def _restart(self) -> None:
        for attempt in itertools.count():
            await asyncio.sleep(RESTART_DELAYS_S[min(attempt, len(RESTART_DELAYS_S) - 1)])
            if self._stopping:
                return
            self.restarts += 1
            try:
                await self._spawn()
                return
            except Exception as exc:  # noqa: BLE001 - try again, later
                log.error("the servo loop did not restart (%s); trying again", exc)

    def public(self) -> dict[str, Any]:
        return {"alive": self.alive, "pid": self.process.pid if self.process is not None else None,
                "restarts": self.restarts, "dropped_frames": self.dropped_frames}


def _on(loop: asyncio.AbstractEventLoop) -> bool:
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:
        return False


class CommandFailed(RuntimeError):
    """The servo loop refused a command: `kind` is its error's class (e.g. "SceneModelError")."""

    def __init__(self, detail: str, kind: str = "") -> None:
        super().__init__(detail)
        self.kind = kind

"""Scene clients that stay connected and read, in a process of their own (their work never shares the measuring
client's interpreter): `python -m bench.scene_readers URL N` opens N scene WebSockets (as N browsers would:
Viser's subprotocol, no compression, no rendering), prints `ready` once each has received the whole scene, and
reads every message Viser sends them until stdin closes; then it prints one JSON line, the bytes each read."""

from __future__ import annotations

import asyncio
import importlib.metadata
import json
import sys

import zstandard
from websockets.asyncio.client import connect

REPLAY_DONE = b"ReplayDoneMessage"
#: Viser's version check, from the installed package's metadata: importing viser would cost the clients' process a
#: quarter of a second of CPU beside the service being measured.
SUBPROTOCOL = f"viser-v{importlib.metadata.version('viser')}"


def replay_done(message: bytes) -> bool:
    """Whether one of Viser's messages (two 8-byte sizes, the zstd-compressed msgpack, raw buffers) holds the
    end of a new client's backlog."""
    size, packed = int.from_bytes(message[:8], "little"), int.from_bytes(message[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(message[16:16 + packed], max_output_size=size)
    return REPLAY_DONE in inner


async def _reader(url: str, got: list[int], k: int, whole: asyncio.Event, stop: asyncio.Event) -> None:
    async with connect(url, subprotocols=[SUBPROTOCOL], max_size=None, compression=None) as ws:
        done = False
        recv = asyncio.ensure_future(ws.recv())
        ended = asyncio.ensure_future(stop.wait())
        while True:
            await asyncio.wait([recv, ended], return_when=asyncio.FIRST_COMPLETED)
            if ended.done():
                recv.cancel()
                return
            message = recv.result()
            got[k] += len(message)
            if not done and isinstance(message, bytes) and replay_done(message):
                done = True
                whole.set()
            recv = asyncio.ensure_future(ws.recv())


async def _main(url: str, n: int) -> list[int]:
    got = [0] * n
    stop = asyncio.Event()
    wholes = [asyncio.Event() for _ in range(n)]
    tasks = [asyncio.create_task(_reader(url, got, k, wholes[k], stop)) for k in range(n)]
    await asyncio.wait_for(asyncio.gather(*(w.wait() for w in wholes)), 60)
    print("ready", flush=True)
    await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)  # until the parent closes stdin
    stop.set()
    await asyncio.gather(*tasks)
    return got


if __name__ == "__main__":
    print(json.dumps(asyncio.run(_main(sys.argv[1], int(sys.argv[2])))), flush=True)

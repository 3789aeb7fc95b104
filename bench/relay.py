"""A bare websockets relay, the floor of this machine and stack: receive on /ws/operator, forward the text
unchanged to every /ws/robot subscriber, nothing else, on asyncio's event loop (`--uvloop`: on uvloop's).
`python -m bench.relay --port 8765 [--compression] [--uvloop]`.
Like the service by default (`EMBODY_WS_COMPRESSION`), it offers no permessage-deflate unless asked."""

from __future__ import annotations

import argparse
import asyncio

import websockets


async def main(port: int, compression: bool = False) -> None:
    subscribers: set = set()

    async def handler(ws) -> None:
        if ws.request.path.startswith("/ws/robot"):
            subscribers.add(ws)
            try:
                await ws.wait_closed()
            finally:
                subscribers.discard(ws)
        else:
            async for message in ws:
                for sub in list(subscribers):
                    try:
                        await sub.send(message)
                    except websockets.ConnectionClosed:
                        subscribers.discard(sub)

    async with websockets.serve(handler, "127.0.0.1", port, max_size=1 << 20,
                                compression="deflate" if compression else None):
        print("ready", flush=True)
        await asyncio.Future()


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--compression", action="store_true", help="offer permessage-deflate")
    parser.add_argument("--uvloop", action="store_true", help="run on uvloop (as the service does by default)")
    args = parser.parse_args()
    if args.uvloop:
        import uvloop

        uvloop.run(main(args.port, args.compression))
    else:
        asyncio.run(main(args.port, args.compression))

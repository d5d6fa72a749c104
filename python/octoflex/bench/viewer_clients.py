"""Headless viewer clients: websocket connections that speak viser's protocol to an
``octoflex view`` server, as many browsers would, without drawing anything.

Run as ``python -m octoflex.bench.viewer_clients URL --clients N`` (the viewers bench and
the tests start it as a separate process, so that killing it is an abrupt disconnect of
every client: no close handshake, as when a laptop lid closes or a tab crashes). Each
client connects with viser's subprotocol (``viser-v<version>``), reports a camera as a
browser does on connect, and reads every message the server sends. With ``--drag X Y Z``
the first client drags the body as the mouse does (viser's ``SceneNodeDragMessage``,
start / update at 20 Hz / end) from that surface point, up and down by ``--drag-amplitude``
metres, holding ``--drag-hold`` s and releasing for as long. Once a second it prints a
JSON line on stdout: clients connected, messages and bytes received, drags started.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time


def _camera_message(position, look_at, fov=0.8, width=1000, height=700) -> dict:
    return {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": list(position), "fov": fov,
            "near": 0.001, "far": 100.0, "image_height": height, "image_width": width, "look_at": list(look_at),
            "up_direction": [0.0, 0.0, 1.0]}


def _drag_message(phase: str, start, end) -> dict:
    return {"type": "SceneNodeDragMessage", "phase": phase, "name": "/body", "instance_index": None,
            "start_position": list(start), "start_screen_pos": [0.5, 0.5], "end_position": list(end),
            "end_screen_pos": [0.5, 0.4], "button": "left", "modifier": None, "owner": ""}


async def _client(index: int, args, stats: dict, stop: asyncio.Event) -> None:
    import msgspec
    import viser
    import websockets

    encode = msgspec.msgpack.encode
    while not stop.is_set():
        try:
            async with websockets.connect(args.url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                                          open_timeout=60) as ws:
                stats["connected"] += 1
                try:
                    eye = [args.look_at[i] + args.distance * d for i, d in enumerate((0.25, -0.95, 0.5))]
                    await ws.send(encode(_camera_message(eye, args.look_at)))
                    drag = asyncio.create_task(_drag_loop(ws, args, stats, stop)) if (args.drag and index == 0) else None
                    try:
                        while not stop.is_set():
                            try:
                                msg = await asyncio.wait_for(ws.recv(), timeout=0.5)
                            except asyncio.TimeoutError:
                                continue
                            stats["messages"] += 1
                            stats["bytes"] += len(msg)
                    finally:
                        if drag is not None:
                            drag.cancel()
                finally:
                    stats["connected"] -= 1
        except (OSError, websockets.exceptions.WebSocketException, asyncio.TimeoutError) as e:
            stats["errors"] += 1
            stats["last_error"] = f"{type(e).__name__}: {e}"
            await asyncio.sleep(0.5)


async def _drag_loop(ws, args, stats: dict, stop: asyncio.Event) -> None:
    import msgspec

    encode = msgspec.msgpack.encode
    start = list(args.drag)
    await asyncio.sleep(args.drag_delay)
    while not stop.is_set():
        t0 = time.perf_counter()
        await ws.send(encode(_drag_message("start", start, start)))
        stats["drags"] += 1
        while time.perf_counter() - t0 < args.drag_hold and not stop.is_set():
            s = math.sin(math.pi * (time.perf_counter() - t0) / args.drag_hold)
            end = [start[0], start[1], start[2] + args.drag_amplitude * s]
            await ws.send(encode(_drag_message("update", start, end)))
            await asyncio.sleep(0.05)
        await ws.send(encode(_drag_message("end", start, start)))
        await asyncio.sleep(args.drag_hold)


async def _main(args) -> None:
    stats = {"connected": 0, "messages": 0, "bytes": 0, "drags": 0, "errors": 0, "last_error": ""}
    stop = asyncio.Event()
    tasks = [asyncio.create_task(_client(i, args, stats, stop)) for i in range(args.clients)]
    t0 = time.perf_counter()
    try:
        while args.seconds <= 0 or time.perf_counter() - t0 < args.seconds:
            await asyncio.sleep(1.0)
            print(json.dumps({"t": round(time.perf_counter() - t0, 2), **stats}), flush=True)
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m octoflex.bench.viewer_clients", description=__doc__.split("\n\n")[0])
    p.add_argument("url", help="the viewer's websocket address, ws://127.0.0.1:PORT")
    p.add_argument("--clients", type=int, default=20)
    p.add_argument("--seconds", type=float, default=0.0, help="stop after this long (default 0: until killed)")
    p.add_argument("--look-at", type=float, nargs=3, default=[0.0, 0.0, 0.0], help="camera target (the body's centre)")
    p.add_argument("--distance", type=float, default=0.3, help="camera distance from the target (m)")
    p.add_argument("--drag", type=float, nargs=3, metavar=("X", "Y", "Z"), help="the first client drags from this surface point")
    p.add_argument("--drag-amplitude", type=float, default=0.02, help="drag height (m)")
    p.add_argument("--drag-hold", type=float, default=2.0, help="seconds held, then as many released")
    p.add_argument("--drag-delay", type=float, default=1.0, help="seconds before the first drag")
    args = p.parse_args(argv)
    try:
        asyncio.run(_main(args))
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""An independent client of Foxglove's WebSocket protocol (the published
ws-protocol: serverInfo, advertise, subscribe, binary message data), for
the viewer's tests: it connects to `ridgeline view`, subscribes to every
channel advertised, listens for SECONDS, and prints what it saw as JSON:
the channels (topic, encoding, schema name), the messages per channel, and
what the checks need decoded from the messages themselves (the cost map's
grid size, the poses, the modes, the LiDAR clouds' points), with its own
small protobuf reader (no Ridgeline or Foxglove code).

usage: foxglove_client.py ws://HOST:PORT SECONDS [--stall | --play SPEED]

--stall: subscribe to every channel, then read nothing for SECONDS (a
client that never reads), then read what is left: whether the server
disconnected it, and what it said.

--play SPEED: against a recording (`ridgeline view FILE.mcap`): play it
through at SPEED with Foxglove's playback control, counting the messages
per channel, then seek to its middle and play to the end again: the
playback states, and the messages after the seek with their earliest log
time. SECONDS bounds the whole.
"""

import asyncio
import json
import struct
import sys

import websockets


def fields(buf):
    """The fields of a protobuf message: (number, wire type, value)."""
    i, out = 0, []
    while i < len(buf):
        key, i = varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(buf, i)
        elif wire == 1:
            value, i = buf[i:i + 8], i + 8
        elif wire == 2:
            n, i = varint(buf, i)
            value, i = buf[i:i + n], i + n
        elif wire == 5:
            value, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out.append((number, wire, value))
    return out


def varint(buf, i):
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def field(buf, number):
    for n, _, v in fields(buf):
        if n == number:
            return v
    return None


def double(v):
    return struct.unpack("<d", v)[0] if v is not None else 0.0


def fixed32(v):
    return struct.unpack("<I", v)[0] if v is not None else 0


def grid(payload):
    """foxglove.Grid: columns (4), cell size (5: x 1, y 2), row stride (6),
    fields (8: name 1), data (9)."""
    cell = field(payload, 5) or b""
    columns = fixed32(field(payload, 4))
    stride = fixed32(field(payload, 6))
    data = field(payload, 9) or b""
    names = [(field(v, 1) or b"").decode() for n, _, v in fields(payload) if n == 8]
    return {
        "columns": columns,
        "rows": len(data) // stride if stride else 0,
        "cell_m": [double(field(cell, 1)), double(field(cell, 2))],
        "fields": names,
    }


def pose_xy(payload):
    """foxglove.PoseInFrame: pose (3) → position (1) → x (1), y (2)."""
    position = field(field(payload, 3) or b"", 1) or b""
    return [double(field(position, 1)), double(field(position, 2))]


def cloud_points(payload):
    """foxglove.PointCloud: point stride (4), data (6)."""
    stride = fixed32(field(payload, 4))
    data = field(payload, 6) or b""
    return len(data) // stride if stride else 0


async def stall(url, seconds):
    """Subscribe to everything advertised, then never read again."""
    async with websockets.connect(
        url, subprotocols=["foxglove.sdk.v1"], max_size=None, max_queue=1, close_timeout=0.5
    ) as ws:
        channels = []
        loop = asyncio.get_running_loop()
        end = loop.time() + 5
        while not channels and loop.time() < end:
            frame = await ws.recv()
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    channels = msg["channels"]
        subs = [{"id": i + 1, "channelId": c["id"]} for i, c in enumerate(channels)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        await asyncio.sleep(seconds)
        # Then read what is left, until the server closes (or 10 s).
        said, frames, closed = [], 0, False
        try:
            while True:
                frame = await asyncio.wait_for(ws.recv(), timeout=10)
                frames += 1
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "status":
                        said.append(msg.get("message", ""))
        except websockets.ConnectionClosed:
            closed = True
        except asyncio.TimeoutError:
            pass
        return {"stalled": True, "channels": len(channels), "closed": closed, "said": said,
                "frames_after": frames}


async def drain(ws, by_sub, counts, quiet):
    """Count the messages that come until none has for QUIET seconds;
    their log times."""
    times = []
    loop = asyncio.get_running_loop()
    until = loop.time() + quiet
    while loop.time() < until:
        try:
            frame = await asyncio.wait_for(ws.recv(), timeout=until - loop.time())
        except asyncio.TimeoutError:
            break
        if isinstance(frame, bytes) and frame[0] == 1:
            until = loop.time() + quiet
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            topic = by_sub.get(sub)
            if topic is not None:
                counts[topic] = counts.get(topic, 0) + 1
                times.append(log_time)
    return times


def playback_request(play, speed, seek, request_id):
    """A PlaybackControlRequest (client binary opcode 3)."""
    rid = request_id.encode()
    return (bytes([3, 0 if play else 1]) + struct.pack("<f", speed)
            + bytes([0 if seek is None else 1]) + struct.pack("<Q", seek or 0)
            + struct.pack("<I", len(rid)) + rid)


def playback_state(frame):
    """A PlaybackState (server binary opcode 5)."""
    status, current, speed, did_seek, n = struct.unpack_from("<BQfBI", frame, 1)
    rid = frame[19:19 + n].decode()
    names = ["playing", "paused", "buffering", "ended"]
    return {"status": names[status] if status < 4 else status, "current": current,
            "speed": round(speed, 3), "did_seek": bool(did_seek), "request_id": rid or None}


async def play(url, seconds, speed):
    """Play a recording through, then from its middle to its end again."""
    out = {"states": [], "passes": []}
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        by_sub, info, asked = {}, {}, loop.time()
        counts, first_log = {}, None
        passes = [None, "middle"]
        while loop.time() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.05, end - loop.time()))
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    info = msg
                    out["capabilities"] = msg.get("capabilities", [])
                elif msg.get("op") == "advertise":
                    subs = []
                    for c in msg["channels"]:
                        by_sub[len(by_sub) + 1] = c["topic"]
                        subs.append({"id": len(by_sub), "channelId": c["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    await ws.send(playback_request(True, speed, None, "first"))
                    asked = loop.time()
                continue
            if frame[0] == 5:
                state = playback_state(frame)
                out["states"].append(state)
                if state["status"] == "ended":
                    wall_s = loop.time() - asked
                    # The data comes on its own queue: what was sent
                    # before the end may come after its state.
                    late = await drain(ws, by_sub, counts, 0.5)
                    first_log = min([t for t in [first_log] + late if t is not None], default=None)
                    out["passes"].append({"seek": passes[0], "messages": counts,
                                          "first_log_ns": first_log, "wall_s": wall_s})
                    passes.pop(0)
                    if not passes:
                        break
                    t = lambda k: info[k]["sec"] * 10**9 + info[k]["nsec"]
                    mid = (t("dataStartTime") + t("dataEndTime")) // 2
                    passes[0] = mid
                    counts, first_log = {}, None
                    await ws.send(playback_request(True, speed, mid, "seek"))
                    asked = loop.time()
                continue
            if frame[0] != 1:
                continue
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            topic = by_sub.get(sub)
            if topic is None:
                continue
            counts[topic] = counts.get(topic, 0) + 1
            first_log = log_time if first_log is None else min(first_log, log_time)
    return out


async def listen(url, seconds):
    seen = {
        "channels": {},
        "messages": {},
        "grids": [],
        "poses": [],
        "modes": [],
        "clouds": [],
        "frames": [],
    }
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        by_sub = {}
        next_sub = 1
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while loop.time() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.05, end - loop.time()))
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    seen["server"] = msg.get("name")
                    seen["capabilities"] = msg.get("capabilities", [])
                elif msg.get("op") == "advertise":
                    subs = []
                    for c in msg["channels"]:
                        seen["channels"][c["topic"]] = {
                            "encoding": c["encoding"],
                            "schema": c["schemaName"],
                        }
                        by_sub[next_sub] = c["topic"]
                        subs.append({"id": next_sub, "channelId": c["id"]})
                        next_sub += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if frame[0] != 1:
                continue  # not message data (time, and so on)
            sub, _log_time = struct.unpack_from("<IQ", frame, 1)
            payload = frame[13:]
            topic = by_sub.get(sub)
            if topic is None:
                continue
            seen["messages"][topic] = seen["messages"].get(topic, 0) + 1
            if topic == "/costmap":
                seen["grids"].append(grid(payload))
            elif topic == "/pose":
                seen["poses"].append(pose_xy(payload))
            elif topic == "/lidar":
                seen["clouds"].append(cloud_points(payload))
            elif topic == "/terrain":
                seen["terrain"] = grid(payload)
            elif topic == "/track":
                # foxglove.PosesInFrame: poses (3), repeated.
                seen["track"] = sum(1 for n, _, _ in fields(payload) if n == 3)
            elif seen["channels"][topic]["schema"] == "foxglove.FrameTransform":
                # foxglove.FrameTransform: parent (2), child (3).
                link = [(field(payload, n) or b"").decode() for n in (2, 3)]
                if link not in seen["frames"]:
                    seen["frames"].append(link)
            elif topic == "/status":
                mode = json.loads(payload)["mode"]
                if not seen["modes"] or seen["modes"][-1] != mode:
                    seen["modes"].append(mode)
            if seen["channels"][topic]["encoding"] == "json":
                seen.setdefault("samples", {})[topic] = json.loads(payload)
    # The first and last poses only: enough to say where it went.
    if seen["poses"]:
        seen["poses"] = [seen["poses"][0], seen["poses"][-1]]
    seen["grids"] = seen["grids"][:1]
    return seen


def main():
    url, seconds, rest = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    if "--stall" in rest:
        result = stall(url, seconds)
    elif "--play" in rest:
        result = play(url, seconds, float(rest[rest.index("--play") + 1]))
    else:
        result = listen(url, seconds)
    print(json.dumps(asyncio.run(result)))


if __name__ == "__main__":
    main()

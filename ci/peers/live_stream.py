"""Independent clients of `heapscan extract --live` (see live_stream.sh)."""
import asyncio
import json
import struct
import subprocess
import sys
from pathlib import Path

import websockets
from mcap_ros2._dynamic import generate_dynamic

hs, work, model = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
passed = failed = 0


def check(ok, what):
    global passed, failed
    if ok:
        passed += 1
    else:
        failed += 1
        print("FAILED:", what)


PLY_TYPES = {"float": "f", "float32": "f", "double": "d", "uchar": "B", "uint8": "B", "uint": "I", "uint32": "I",
             "int": "i", "int32": "i", "ushort": "H", "short": "h"}


def ply_points(path):
    """x y z of a binary little-endian PLY's vertices."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len("end_header\n")
    header = data[:end].decode().splitlines()
    check("format binary_little_endian 1.0" in header, f"{path}: binary PLY")
    props, count = [], 0
    for line in header:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            count = int(parts[2])
        elif parts[0] == "property" and parts[1] != "list":
            props.append((parts[2], PLY_TYPES[parts[1]]))
    fmt = "<" + "".join(t for _, t in props)
    size = struct.calcsize(fmt)
    names = [n for n, _ in props]
    ix, iy, iz = names.index("x"), names.index("y"), names.index("z")
    return [tuple(struct.unpack_from(fmt, data, end + k * size)[i] for i in (ix, iy, iz)) for k in range(count)]


async def client(addr, stop_after=None, heard=None):
    """Subscribes to every channel as advertised; decodes every message. stop_after: stop reading after that many
    binary messages (the connection stays open)."""
    decoders, topics, n = {}, {}, 0
    async with websockets.connect(f"ws://{addr}/", subprotocols=["foxglove.websocket.v1"], max_size=None) as ws:
        async for m in ws:
            if isinstance(m, str):
                v = json.loads(m)
                if v["op"] == "advertise":
                    subs = []
                    for c in v["channels"]:
                        decoders[c["id"]] = generate_dynamic(c["schemaName"], c["schema"])[c["schemaName"]]
                        topics[c["id"]] = (c["topic"], c["schemaName"])
                        subs.append({"id": c["id"], "channelId": c["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            sub, stamp = struct.unpack_from("<IQ", m, 1)
            msg = decoders[sub](m[13:])
            if heard is not None:
                heard.setdefault(stamp, {})[topics[sub][0]] = (topics[sub][1], msg)
            n += 1
            if stop_after is not None and n >= stop_after:
                await asyncio.sleep(3600)
    return n


def run_extract(out, live, clients, rate="0"):
    args = [hs, "--json", "extract", "--model", model, "--replay", str(work / "rgbd.mcap"), "--rate", rate,
            "--out", str(work / out), "--score-threshold", "0.3"]
    if live:
        args += ["--live", "127.0.0.1:0", "--wait-clients", str(len(clients))]
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    async def main():
        tasks = []
        if live:
            line = ""
            while "ws://" not in line:
                line = await asyncio.to_thread(p.stderr.readline)
                if not line:
                    raise SystemExit("heapscan ended before it listened")
            addr = line.split("ws://")[1].split()[0]
            tasks = [asyncio.create_task(c(addr)) for c in clients]
        out_text = await asyncio.to_thread(p.stdout.read)
        await asyncio.to_thread(p.wait)
        for t in tasks:
            t.cancel()
        return json.loads(out_text)

    return asyncio.run(main())


# Every message decodes; the clouds equal the PLY files of their frames.
heard = {}
r = run_extract("decode", True, [lambda a: client(a, heard=heard)])
start = 1_700_000_000_000_000_000
clouds = points = 0
for stamp, topics in heard.items():
    frame = work / "decode" / f"frame_{(stamp - start) // 33_333_333:06}"
    for topic, (schema, msg) in topics.items():
        if schema == "sensor_msgs/msg/PointCloud2":
            rec = [struct.unpack_from("<fff", msg.data, k * msg.point_step) for k in range(msg.width * msg.height)]
            ply = next(frame.glob(f"class_{topic.rsplit('_', 1)[1]}_*.ply"))
            check(rec == ply_points(ply), f"{topic} at {stamp}: points differ from {ply}")
            clouds += 1
            points += len(rec)
        elif schema == "visualization_msgs/msg/MarkerArray":
            check(msg.markers[0].action == 3, "DELETEALL first")
        elif schema == "sensor_msgs/msg/Image":
            check(msg.encoding == "rgb8" and len(msg.data) == msg.step * msg.height, "overlay image")
        elif schema == "geometry_msgs/msg/PoseArray":
            check(all(abs(p.orientation.w ** 2 + p.orientation.x ** 2 + p.orientation.y ** 2 + p.orientation.z ** 2 - 1) < 1e-9 for p in msg.poses), "unit quaternions")
        elif schema == "tf2_msgs/msg/TFMessage":
            check(msg.transforms[0].child_frame_id == "camera_color_optical_frame", "tf child frame")
check(clouds > 0, "some clouds")
print(f"websockets + mcap-ros2-support: {len(heard)} frames, every message decoded; {clouds} PointCloud2 "
      f"({points} points) equal to the PLY files")

# The cost of streaming.
alone = run_extract("alone", False, [])
one = run_extract("one", True, [client])
stall = run_extract("stall", True, [client, lambda a: client(a, stop_after=20)])


def row(name, r):
    live = r.get("live") or {}
    rs, ps = live.get("read_to_sent_ms", {}), live.get("publish_to_sent_ms", {})
    c = r["compute_ms"]
    clients = "; ".join(f"client {x['id']}: {x['frames_sent']} sent, {x['frames_dropped']} dropped, read->sent "
                        f"p50 {x['read_to_sent_ms']['p50']:.1f} p99 {x['read_to_sent_ms']['p99']:.1f} ms"
                        for x in live.get("clients", []))
    print(f"{name:<28} {r['fps']:6.2f} frames/s  compute p50 {c['p50']:7.1f} p99 {c['p99']:7.1f} ms  "
          f"messages {r['ms_per_frame']['messages']:5.2f} ms"
          + (f"  read->sent p50 {rs['p50']:7.1f} p99 {rs['p99']:7.1f}  publish->sent p50 {ps['p50']:5.2f} "
             f"p99 {ps['p99']:5.2f} ms  {clients}" if live else ""))


# Paced below the throughput, so that no frame waits for the one before it: the latency of a live camera.
rate = 0.4 * alone["fps"] / 30.0
paced_alone = run_extract("paced_alone", False, [], rate=f"{rate:.4f}")
paced = run_extract("paced", True, [client], rate=f"{rate:.4f}")
print(f"{alone['frames']} frames of 640 x 480 replayed as fast as processed ('compute': read to clouds made, "
      f"with the wait behind the frames before):")
row("no live stream", alone)
row("live, one client", one)
row("live, one of two stopped", stall)
print(f"the same paced at {30 * rate:.2f} frames/s, 0.4 of the throughput (no wait: a live camera's latency):")
row("no live stream", paced_alone)
row("live, one client", paced)
check(one["frames"] == alone["frames"] == stall["frames"], "every frame extracted in every run")
check(paced["skipped"] == 0 and paced["frames"] == alone["frames"], "paced below the throughput: no frame skipped")
cs = stall["live"]["clients"]
check(any(x["frames_dropped"] > 0 for x in cs) and max(x["frames_sent"] for x in cs) >= stall["frames"] - 1,
      "the stopped client loses frames, the reading one gets them all")
print(f"{passed} passed, {failed} failed")
sys.exit(1 if failed else 0)

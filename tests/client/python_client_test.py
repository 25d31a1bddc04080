#!/usr/bin/env python3
"""The Positioning contract from a second language, as a phone app would use it.

Generates Python stubs from proto/headway/v1 (protoc + grpc_python_plugin), starts a
separate headwayd on loopback, streams a simulated walk read straight from its *.hwlog,
and checks the answers: every batch acknowledged, one update per step with increasing
step numbers, and exactly the track `headway replay` (the C++ client) gets for the same
log. Also checks that a wrong token is refused.

usage: python_client_test.py HEADWAY HEADWAYD   (exit 77 = skipped: no python3-grpcio)
"""
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

try:
    import grpc
    from google.protobuf.internal.decoder import _DecodeVarint32
except ImportError:
    print("SKIP: python3-grpcio / python3-protobuf not installed")
    sys.exit(77)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def fail(msg):
    print("FAIL: " + msg)
    sys.exit(1)


def gen_stubs(out):
    plugin = shutil.which("grpc_python_plugin")
    if not plugin:
        fail("grpc_python_plugin not found (package protobuf-compiler-grpc)")
    protos = ["headway/v1/sensors.proto", "headway/v1/hwlog.proto", "headway/v1/positioning.proto"]
    subprocess.run(["protoc", "--proto_path=" + os.path.join(ROOT, "proto"), "--python_out=" + out,
                    "--grpc_out=" + out, "--plugin=protoc-gen-grpc=" + plugin] + protos,
                   check=True)
    sys.path.insert(0, out)


def read_hwlog(path, hwlog_pb2):
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"HWLOG\0\0\1":
        fail(path + ": not a headway log")
    pos = 8
    records = []
    first = True
    while pos < len(data):
        size, pos = _DecodeVarint32(data, pos)
        chunk = data[pos:pos + size]
        pos += size
        if first:  # the LogHeader
            first = False
            continue
        rec = hwlog_pb2.LogRecord()
        rec.ParseFromString(chunk)
        records.append(rec)
    return records


def main():
    headway, headwayd = sys.argv[1], sys.argv[2]
    tmp = tempfile.mkdtemp()
    server = None
    gen_stubs(tmp)
    from headway.v1 import hwlog_pb2, positioning_pb2, positioning_pb2_grpc  # generated
    try:
        walk = os.path.join(tmp, "walk.hwlog")
        subprocess.run([headway, "sim", "--out", walk, "--duration", "60", "--seed", "3"],
                       check=True, stdout=subprocess.DEVNULL)
        tokens = os.path.join(tmp, "tokens")
        with open(tokens, "w") as f:
            # Two users: a user's second session would start from what the
            # first learnt, so each client streams as its own new user.
            f.write("tok-py pyuser\ntok-cpp cppuser\n")
        log = open(os.path.join(tmp, "headwayd.log"), "w")
        server = subprocess.Popen([headwayd, "--insecure", "--listen", "127.0.0.1:0",
                                   "--tokens", tokens], stdout=log, stderr=subprocess.STDOUT)
        port = None
        for _ in range(100):
            time.sleep(0.1)
            m = re.search(r" port=(\d+)", open(log.name).read())
            if m:
                port = m.group(1)
                break
        if not port:
            fail("headwayd did not report its port")
        channel = grpc.insecure_channel("127.0.0.1:" + port)
        stub = positioning_pb2_grpc.PositioningStub(channel)

        records = read_hwlog(walk, hwlog_pb2)

        def requests(session):
            yield positioning_pb2.TrackRequest(
                open=positioning_pb2.OpenSession(session_id=session, map_id="office"))
            seq = 0
            for rec in records:
                kind = rec.WhichOneof("record")
                if kind == "imu":
                    seq += 1
                    batch = positioning_pb2.TrackRequest()
                    batch.imu.CopyFrom(rec.imu)
                    batch.imu.seq = seq
                    yield batch
                elif kind == "beacon_scan":
                    yield positioning_pb2.TrackRequest(beacon_scan=rec.beacon_scan)
                elif kind == "beacon_fix":
                    yield positioning_pb2.TrackRequest(beacon_fix=rec.beacon_fix)
            yield positioning_pb2.TrackRequest(close=positioning_pb2.CloseSession())

        batches = sum(1 for r in records if r.WhichOneof("record") == "imu")
        acks, updates, opened, closed = [], [], None, None
        md = [("authorization", "Bearer tok-py")]
        for resp in stub.Track(requests("py-1"), metadata=md):
            kind = resp.WhichOneof("msg")
            if kind == "opened":
                opened = resp.opened
            elif kind == "ack":
                acks.append(resp.ack.seq)
            elif kind == "update":
                updates.append(resp.update)
            elif kind == "closed":
                closed = resp.closed
        if opened is None or opened.resumed:
            fail("expected a new session to be opened")
        if acks != list(range(1, batches + 1)):
            fail("every batch acknowledged once, in order (%d acks for %d batches)"
                 % (len(acks), batches))
        if len(updates) < 50 or closed is None or closed.steps < len(updates):
            fail("an update per step (%d updates)" % len(updates))
        steps = [u.step for u in updates]
        if steps != sorted(set(steps)):
            fail("step numbers increase")

        # The C++ client on the same log gets the same track.
        csv = os.path.join(tmp, "cpp.csv")
        subprocess.run([headway, "replay", "--server", "127.0.0.1:" + port, "--insecure",
                        "--token", "tok-cpp", "--log", walk, "--out", csv], check=True,
                       stdout=subprocess.DEVNULL)
        rows = open(csv).read().splitlines()[1:]
        mine = ["%.3f,%.3f,%.3f" % (u.t_ns / 1e9, u.x_m, u.y_m) for u in updates]
        theirs = [",".join(r.split(",")[:3]) for r in rows]
        if mine != theirs:
            diff = next(i for i, (a, b) in enumerate(zip(mine, theirs)) if a != b) \
                if len(mine) == len(theirs) else -1
            fail("Python and C++ clients disagree (%d vs %d rows, first difference at %d)"
                 % (len(mine), len(theirs), diff))

        # The map descriptor, as a phone app would fetch it to draw the floor.
        d = stub.GetMap(positioning_pb2.GetMapRequest(map_id="office", include_image=True),
                        metadata=[("authorization", "Bearer tok-py")])
        if d.info.map_id != "office" or len(d.walls) != d.info.walls or not d.paths \
                or not d.image_png.startswith(b"\x89PNG"):
            fail("GetMap: a descriptor with walls, paths and a PNG image")

        try:
            for _ in stub.Track(requests("py-2"), metadata=[("authorization", "Bearer nope")]):
                pass
            fail("a wrong token must be refused")
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.UNAUTHENTICATED:
                fail("wrong token: expected UNAUTHENTICATED, got %s" % e.code())
        print("python_client_test: %d batches, %d updates, identical to the C++ client"
              % (batches, len(updates)))
    finally:
        if server:
            server.terminate()
            server.wait(timeout=10)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Two replicas race for one session (container scenario 10).

A phone streams to replica A; its new connection lands on replica B while the
old stream to A still looks alive. B is refused (UNAVAILABLE) until A hands
the session over; then B resumes it where A left it, and A's stream is told
why it is refused. Exactly one stream wins, and the track is not forked: A's
updates followed by B's are the single-server track.

usage: race.py ADDR_A ADDR_B TOKEN WALK.hwlog REFERENCE.csv
"""
import os
import queue
import sys
import tempfile
import time

import grpc

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "client"))
from python_client_test import fail, gen_stubs, read_hwlog  # noqa: E402

FIRST = 10  # batches sent through A


def main():
    addr_a, addr_b, token, walk, reference = sys.argv[1:6]
    gen_stubs(tempfile.mkdtemp())
    from headway.v1 import hwlog_pb2, positioning_pb2, positioning_pb2_grpc  # generated

    session = "race-1"
    md = [("authorization", "Bearer " + token), ("x-headway-session", session)]
    # The log as Track messages: (seq of the last batch at or before, message).
    msgs, seq = [], 0
    for rec in read_hwlog(walk, hwlog_pb2):
        kind = rec.WhichOneof("record")
        m = positioning_pb2.TrackRequest()
        if kind == "imu":
            seq += 1
            m.imu.CopyFrom(rec.imu)
            m.imu.seq = seq
        elif kind in ("beacon_scan", "beacon_fix"):
            getattr(m, kind).CopyFrom(getattr(rec, kind))
        else:
            continue
        msgs.append((seq, m))

    def stream(addr, open_msg):
        q = queue.Queue()
        q.put(open_msg)
        stub = positioning_pb2_grpc.PositioningStub(grpc.insecure_channel(addr))
        responses = stub.Track(iter(q.get, None), metadata=md)
        return q, responses

    def until_ack(responses, seq, updates):
        for r in responses:
            kind = r.WhichOneof("msg")
            if kind == "update":
                updates.append(r.update)
            elif kind == "ack":
                updates.extend(r.ack.updates)
                if r.ack.seq == seq:
                    return
        fail("stream ended before ack %d" % seq)

    open_a = positioning_pb2.TrackRequest(
        open=positioning_pb2.OpenSession(session_id=session, map_id="office"))
    qa, ra = stream(addr_a, open_a)
    if next(ra).WhichOneof("msg") != "opened":
        fail("A: no opened")
    updates = []
    for s, m in msgs:
        if s > FIRST or (s == FIRST and not m.HasField("imu")):
            break
        qa.put(m)
        if m.HasField("imu"):
            until_ack(ra, s, updates)

    # B: the same session, the phone's new connection. Refused while A holds
    # it; A hands it over at its next lease renewal.
    t0 = time.time()
    refusals = 0
    while True:
        open_b = positioning_pb2.TrackRequest(open=positioning_pb2.OpenSession(
            session_id=session, map_id="office", client_acked_seq=FIRST))
        qb, rb = stream(addr_b, open_b)
        try:
            first = next(rb)
            break
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.UNAVAILABLE or time.time() - t0 > 60:
                fail("B: %s %s" % (e.code(), e.details()))
            refusals += 1
            qb.put(None)
            time.sleep(0.3)
    if not first.opened.resumed or first.opened.last_acked_seq != FIRST:
        fail("B did not resume A's session at batch %d (resumed=%s, last_acked_seq=%d)"
             % (FIRST, first.opened.resumed, first.opened.last_acked_seq))
    handover_s = time.time() - t0
    last = 0
    for s, m in msgs:
        if s < FIRST or (s == FIRST and m.HasField("imu")):
            continue
        qb.put(m)
        if m.HasField("imu"):
            until_ack(rb, s, updates)
            last = s
    qb.put(positioning_pb2.TrackRequest(close=positioning_pb2.CloseSession()))
    closed = [r for r in rb if r.WhichOneof("msg") == "closed"]
    if not closed:
        fail("B: no closed")

    # A's stream still sends: refused, and told why.
    qa.put(next(m for s, m in msgs if m.HasField("imu") and s == FIRST + 1))
    try:
        for _ in ra:
            pass
        fail("A's stream was not refused after the hand-over")
    except grpc.RpcError as e:
        if e.code() != grpc.StatusCode.ABORTED or "moved to another replica" not in e.details():
            fail("A: expected ABORTED 'moved to another replica', got %s %s"
                 % (e.code(), e.details()))
        a_status = "%s: %s" % (e.code().name, e.details())
    qa.put(None)

    # Not forked: A's updates then B's are the single-server track.
    seen, track = set(), []
    for u in updates:
        if u.step not in seen:
            seen.add(u.step)
            track.append("%.3f,%.3f,%.3f" % (u.t_ns / 1e9, u.x_m, u.y_m))
    ref = [",".join(r.split(",")[:3]) for r in open(reference).read().splitlines()[1:]]
    if track != ref:
        fail("the track is forked: %d rows vs %d in the single-server run" % (len(track), len(ref)))
    print("B refused %d times, resumed at batch %d after %.1f s and ran to batch %d; A's stream "
          "ended with %s; the track is the single-server one (%d steps)"
          % (refusals, FIRST, handover_s, last, a_status, len(track)))


if __name__ == "__main__":
    main()

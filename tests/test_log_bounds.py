"""The flight log stays bounded whatever stations send: payloads cut, directory capped."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from roverd.log.flightlog import FlightRecorder
from roverd.log.flightlog_reader import read_log
from roverd.loop.intake import LOGGED_REFUSAL_BYTES
from roverd.loop.rover import Rover

from .fakes import FakeLink
from .test_rover import Rig


def test_refused_payloads_are_logged_cut_with_their_length(tmp_path: Path) -> None:
    rig = Rig()
    recorder = FlightRecorder(tmp_path / "r.mcap", {"source": "roverd"}, "")
    rig.rover.recorder = recorder
    big = json.dumps({"command": {"type": "heartbeat", "pad": "x" * 100_000}}).encode()
    for _ in range(50):
        reply = rig.send_raw(big)
        assert not reply["accepted"] and "too large" in reply["reason"]
    rig.send({"type": "heartbeat"})
    recorder.close()
    records = [r for _t, _n, r in read_log(tmp_path / "r.mcap", ["/command"])]
    refused = [r for r in records if r["payload_bytes"] == len(big)]
    assert len(refused) == 50
    assert all(len(r["payload"]) <= LOGGED_REFUSAL_BYTES for r in refused)
    assert all(r["station"] == "laptop" for r in records)
    accepted = [r for r in records if r["payload_bytes"] < 200]
    assert accepted and all(len(r["payload"]) == r["payload_bytes"] for r in accepted)
    # 50 x 100 kB received; the whole log is a small fraction of that
    assert (tmp_path / "r.mcap").stat().st_size < 200_000


def test_the_log_directory_stays_under_its_cap(tmp_path: Path) -> None:
    for i in range(3):  # older runs' logs, oldest first
        old = tmp_path / f"old-{i}.mcap"
        old.write_bytes(b"x" * 300_000)
        t = time.time() - 1000 + i
        os.utime(old, (t, t))
    cap = 1_000_000
    recorder = FlightRecorder(
        tmp_path / "run.mcap", {"source": "roverd"}, "", max_bytes=200_000, max_total_bytes=cap
    )
    record = {"t_s": 0.0, "pad": "y" * 1000}
    for k in range(3000):  # about 3 MB in 200 kB files
        recorder.log("/tick", k, record)
        if k % 100 == 0:
            time.sleep(0.02)  # let the writer keep up (a full queue drops, which is not this test)
    recorder.close()
    files = list(tmp_path.glob("*.mcap"))
    total = sum(p.stat().st_size for p in files)
    assert total <= cap + 250_000  # the cap, plus at most the file being written
    assert not (tmp_path / "old-0.mcap").exists()  # the oldest went first
    assert recorder.stats.pruned >= 3
    assert (tmp_path / "run.mcap").exists() or len(recorder.paths) > 1


def test_presence_and_commands_are_bounded_per_tick() -> None:
    cfg_rig = Rig()
    link: FakeLink = cfg_rig.link
    for i in range(20_000):
        link.presence.append((f"s{i}", True))
    for _ in range(500):
        link.inbox.append(("laptop", b'{"command": {"type": "heartbeat"}}'))
    rover: Rover = cfg_rig.rover
    before = rover.counters.commands_accepted + rover.counters.commands_rate_limited
    cfg_rig.run(0.01)  # one tick
    handled = rover.counters.commands_accepted + rover.counters.commands_rate_limited - before
    assert handled <= 16
    assert len(link.presence) >= 20_000 - 16
    assert len(rover.authority.stations.alive) <= 17

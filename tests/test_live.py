"""`mcaplace live`: a recording played against a model, recognised online, published on a Foxglove WebSocket
server and recorded; what it records is what `match --online` writes; a real client sees the channels;
Ctrl-C closes the recording; bad sources and options are one-line errors."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SAMPLE, SHARED, assert_bad_input
from mcaplace.io import open_recording
from mcaplace.outputs.channels import MATCH_IMAGE_TOPIC, LOG_TOPIC, MATCH_TOPIC, ROUTE_TOPIC

PY = sys.executable


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list] = {}
    with open_recording(path) as rec:
        for _, channel, message in rec.iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


def _start(*args, cwd: Path) -> tuple[subprocess.Popen, str]:
    """`mcaplace live ...` in a process of its own; (process, the URL it serves)."""
    proc = subprocess.Popen([PY, "-m", "mcaplace", "live", *map(str, args), "--port", "0"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.startswith("serving ws://"), (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc, line.split()[1].rstrip(":")


def test_live_records_what_match_online_writes_and_evaluate_reads_it(tmp_path, run_cli, sample_default,
                                                                       sample_summer, sample_winter):
    model = sample_default[0]
    live, matched = tmp_path / "live.mcap", tmp_path / "match.mcap"
    result = run_cli("live", model, sample_winter, "--rate", "max", "--port", "0", "-o", live,
                     "--reference", sample_summer, "-q")
    assert result.code == 0, result.err
    assert "serving ws://localhost:" in result.out and "300 frames recognised" in result.out
    assert run_cli("match", model, sample_winter, "--online", "-o", matched, "--reference", sample_summer,
                   "-q").code == 0
    a, b = _messages(matched), _messages(live)
    assert set(a) == set(b) and ROUTE_TOPIC in a
    for topic in a:
        if topic != LOG_TOPIC:  # the log says which command ran, and live's last line its latency
            assert a[topic] == b[topic], topic
    with open_recording(matched) as x, open_recording(live) as y:
        scores = {r.name: r.data for r in x.attachments()}, {r.name: r.data for r in y.attachments()}
        meta = y.metadata()["mcaplace.match"]
    assert scores[0]["scores.npz"] == scores[1]["scores.npz"]
    assert meta["live"] == "True" and meta["dropped"] == "0" and float(meta["latency_p50_ms"]) > 0
    assert run_cli("evaluate", live, "-o", tmp_path / "report", "-q").code == 0
    # An existing recording is not replaced without --overwrite.
    assert_bad_input(run_cli("live", model, sample_winter, "--rate", "max", "--no-serve", "-o", live), "live.mcap")


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
@pytest.mark.timeout(120)
def test_a_client_sees_the_channels_and_a_late_one_gets_the_route(tmp_path, sample_default, sample_summer,
                                                                  sample_winter):
    """A plain WebSocket client speaking Foxglove's protocol: the advertised channels are match's, with their
    schemas; subscribed, it receives the camera, the matches and, connecting after the start, the route."""
    pytest.importorskip("websockets")
    proc, url = _start(sample_default[0], sample_winter, "--rate", "25", "--reference", sample_summer,
                       "-o", tmp_path / "live.mcap", cwd=tmp_path)

    try:
        assert _first_matches(url, 10) == 10  # the run is under way: the next client is a late one
        channels, got = _subscribe(url, 3.0)
        second, late = _subscribe(url, 1.5)  # clients come and go; this one joins once frames were shown
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 130, err
    topics = {c["topic"]: c for c in channels.values()}
    assert {MATCH_TOPIC, MATCH_IMAGE_TOPIC, ROUTE_TOPIC, "/camera/image/compressed", "/gps"} <= set(topics)
    assert topics[MATCH_TOPIC]["schemaName"] == "mcaplace.PlaceMatch" and topics[MATCH_TOPIC]["encoding"] == "json"
    assert topics[MATCH_IMAGE_TOPIC]["schemaName"] == "foxglove.CompressedImage"
    assert set(topics) == {c["topic"] for c in second.values()}
    matches = [json.loads(data) for _, data in got[MATCH_TOPIC]]
    assert len(matches) >= 20 and all("place_frame" in m and "confidence" in m for m in matches)
    # Joining after the first client saw frames, a viewer gets the answers from the run's first frame (the
    # history, then live), each once (but the one published as it subscribed, which may come twice); the
    # log from its first line, the query's track from its start.
    for seen in (got, late):
        indices = sorted(json.loads(data)["frame_index"] for _, data in seen[MATCH_TOPIC])
        assert sorted(set(indices)) == list(range(0, indices[-1] + 1)), indices[:40]
        assert len(indices) - len(set(indices)) <= 1
        assert any(b"live: model" in data for _, data in seen[LOG_TOPIC]), (seen is late, [d[:60] for _, d in seen[LOG_TOPIC]])
        assert len(seen["/gps"]) >= indices[-1]
    assert len(late[MATCH_TOPIC]) > len(matches)
    assert got[ROUTE_TOPIC] and b"LineString" in got[ROUTE_TOPIC][0][1]  # the route, though it was published before
    assert len(got["/camera/image/compressed"]) >= 20
    # Stopped by Ctrl-C: the recording is closed, valid and holds what was published.
    recorded = _messages(tmp_path / "live.mcap")
    assert 0 < len(recorded[MATCH_TOPIC]) < 300 and "interrupted" in out


@pytest.mark.timeout(120)
@pytest.mark.parametrize("source", ["recording", "folder"])
def test_every_channel_is_advertised_before_anyone_is_told_where_to_connect(tmp_path, sample_default, sample_winter,
                                                                            source):
    """The source's channels (camera, GPS) exist before the server's address is given, as the match channels
    do: a channel made while a client connects can miss it (foxglove-sdk answers the subscription "Unknown
    channel ID" and the viewer never shows that topic). The run waits for `on_serving` to return, so the
    client's first advertisement is the whole set, whenever it connects."""
    pytest.importorskip("websockets")
    import websockets

    from mcaplace.options import LiveOptions
    from mcaplace.stages import live

    async def first_advertisement(url: str) -> set[str]:
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
            while True:
                msg = await asyncio.wait_for(ws.recv(), 30)
                if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                    return {c["topic"] for c in json.loads(msg)["channels"]}

    seen: list[set[str]] = []
    played = sample_winter if source == "recording" else SAMPLE / "winter"
    live.main(sample_default[0], str(played), None, LiveOptions(port=0, max_frames=3),
              on_serving=lambda url: seen.append(asyncio.run(first_advertisement(url))))
    expected = {MATCH_TOPIC, ROUTE_TOPIC, LOG_TOPIC, "/camera/image/compressed"}
    assert expected | ({"/gps"} if source == "recording" else set()) <= seen[0], seen


def _subscribe(url: str, seconds: float, topics=None, enough=lambda got: False) -> tuple[dict, dict]:
    """A plain client of Foxglove's protocol: subscribed to every advertised channel (or those of `topics`),
    for `seconds` or until `enough(got)`; (channels by id, [(log time, bytes)] by topic)."""
    import websockets

    async def listen() -> tuple[dict, dict]:
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
            channels, got = {}, {}
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline and not enough(got):
                try:
                    frame = await asyncio.wait_for(ws.recv(), 1.0)
                except asyncio.TimeoutError:
                    continue
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise":
                        new = {c["id"]: c for c in msg["channels"] if topics is None or c["topic"] in topics}
                        channels.update(new)
                        if new:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": cid, "channelId": cid} for cid in new]}))
                    continue
                op, sub, log_time = struct.unpack("<BIQ", frame[:13])
                if op == 1:
                    got.setdefault(channels[sub]["topic"], []).append((log_time, frame[13:]))
            return channels, got

    return asyncio.run(listen())


def _first_matches(url: str, count: int, seconds: float = 120.0) -> int:
    """Wait for `count` answers on /mcaplace/match (the event a test needs, not a guessed time); how many came."""
    _, got = _subscribe(url, seconds, {MATCH_TOPIC}, lambda got: len(got.get(MATCH_TOPIC, [])) >= count)
    return len(got.get(MATCH_TOPIC, []))


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
@pytest.mark.timeout(120)
def test_a_source_damaged_while_it_plays_keeps_the_frames_before_it(tmp_path, sample_default, sample_winter):
    """Issue #35 item 11: a recording truncated while `live` plays it ends the run with one line naming it
    (exit 2), and the recording keeps the frames before the damage (the close does not read the damaged
    source again for its attachments and metadata)."""
    source = tmp_path / "playing.mcap"
    shutil.copyfile(sample_winter, source)
    proc, url = _start(sample_default[0], source, "--rate", "25", "-o", tmp_path / "live.mcap", cwd=tmp_path)
    try:
        assert _first_matches(url, 5) == 5  # playing its first chunk: the later ones are read as it gets there
        with open(source, "r+b") as f:
            f.truncate(source.stat().st_size * 45 // 100)
    finally:
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"mcaplace: error: {source}:") and f"recorded in {tmp_path / 'live.mcap'}" in last, last
    with open_recording(tmp_path / "live.mcap") as rec:
        n = sum(1 for _ in rec.iter_messages([MATCH_TOPIC]))
        assert "scores.npz" in {a.name for a in rec.attachments()}
    assert 5 <= n < 300


@pytest.mark.slow  # end to end, over 4 s: run by .ci/run (python -m pytest -m slow)
@pytest.mark.timeout(120)
@pytest.mark.parametrize("quiet", [False, True], ids=["normal", "quiet"])
def test_the_sdks_own_lines_are_prefixed_and_quiet_under_q(tmp_path, sample_default, sample_winter, quiet):
    """Issue #35 item 16: what the Foxglove SDK says of a viewer (here one that sends a message that is not
    JSON) is a `mcaplace: ...: foxglove:` line like every other, and `-q` leaves it out."""
    import websockets

    proc, url = _start(sample_default[0], sample_winter, "--rate", "25", *(["-q"] if quiet else []), cwd=tmp_path)

    async def misbehave() -> None:
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
            await ws.recv()
            await ws.send("not json")

    try:
        asyncio.run(misbehave())
        assert _first_matches(url, 5) == 5  # the server went on serving after the bad message: it was read
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    lines = err.strip().splitlines()
    assert all(line.startswith("mcaplace: ") for line in lines), lines
    said = [line for line in lines if "foxglove: Invalid message" in line]
    assert (not said) if quiet else said, lines


def test_ctrl_c_ends_a_live_run_within_a_second_with_the_recording_kept(tmp_path, sample_default, sample_winter):
    proc, url = _start(sample_default[0], sample_winter, "--rate", "2", "-o", tmp_path / "live.mcap", cwd=tmp_path)
    assert _first_matches(url, 2) == 2  # the run is under way: two frames are published
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=20)
    # Within a second on an idle machine (docs/live.md); 3 s leaves room for a busy one and still fails a run that
    # plays on (150 s of frames are left at this pace).
    assert time.monotonic() - sent < 3.0 and proc.returncode == 130, err  # 128 + SIGINT, as every command
    assert "interrupted" in out and "Traceback" not in err
    with open_recording(tmp_path / "live.mcap") as rec:
        n = sum(1 for _ in rec.iter_messages([MATCH_TOPIC]))
        assert "scores.npz" in {a.name for a in rec.attachments()}
    assert 2 <= n <= 10  # the two seen, and what came while the signal was on its way
    assert not [p for p in tmp_path.iterdir() if p.name != "live.mcap"]  # no temporary file left


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_live_run_ended_by_a_signal_says_which(tmp_path, sample_default, sample_winter, sig):
    """SIGTERM and SIGHUP (a terminal hung up) end a live run as Ctrl-C does: at once, the recording kept,
    exit 128 + the signal (a source that ends exits 0: a script tells the two apart)."""
    proc, url = _start(sample_default[0], sample_winter, "--rate", "2", "-o", tmp_path / "live.mcap", cwd=tmp_path)
    assert _first_matches(url, 1) == 1
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 128 + sig, err
    assert "interrupted" in out and "Traceback" not in err
    with open_recording(tmp_path / "live.mcap") as rec:
        assert sum(1 for _ in rec.iter_messages([MATCH_TOPIC])) >= 1


def test_frames_behind_the_pace_are_dropped_and_counted(tmp_path, run_cli, sample_default, sample_winter):
    """At 1,000 times the recorded pace (a frame every millisecond) recognition cannot keep up: frames whose
    successor is already due are dropped, counted, and never queued; the ones recognised are recorded."""
    result = run_cli("live", sample_default[0], sample_winter, "--rate", "1000", "--no-serve",
                     "-o", tmp_path / "live.mcap", "-q")
    assert result.code == 0, result.err
    with open_recording(tmp_path / "live.mcap") as rec:
        meta = rec.metadata()["mcaplace.match"]
        recognised = sum(1 for _ in rec.iter_messages([MATCH_TOPIC]))
        cameras = sum(1 for _ in rec.iter_messages(["/camera/image/compressed"]))
    assert int(meta["dropped"]) > 0 and recognised + int(meta["dropped"]) == 300 == cameras
    assert int(meta["frames"]) == recognised and f"{meta['dropped']} dropped" in result.out


def test_live_from_a_folder_and_from_a_stream(tmp_path, run_cli, sample_default):
    import cv2

    model = sample_default[0]
    result = run_cli("live", model, SAMPLE / "winter", "--fps", "1", "--rate", "max", "--no-serve",
                     "--max-frames", "40", "-o", tmp_path / "folder.mcap", "-q")
    assert result.code == 0, result.err
    got = _messages(tmp_path / "folder.mcap")
    places = [json.loads(d)["place_frame"] for _, d in got[MATCH_TOPIC]]
    assert len(places) == 40 and len(got["/camera/image/compressed"]) == 40
    # (The sample's summer frames 0-15 are black: "not on this route" until the route can be seen.)
    assert np.mean(np.abs(np.array(places[20:]) - np.arange(20, 40)) <= 2) >= 0.9
    # A stream (here a video given as a URL): frames as they come, the reader keeping the latest only.
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 32))
    for name in sorted((SAMPLE / "winter").glob("*.png"))[:30]:
        writer.write(cv2.imread(str(name)))
    writer.release()
    result = run_cli("live", model, f"file://{video}", "--no-serve", "-o", tmp_path / "stream.mcap", "-q")
    assert result.code == 0, result.err
    seen = len(_messages(tmp_path / "stream.mcap")[MATCH_TOPIC])
    assert 1 <= seen <= 30 and f"{30 - seen} dropped" in result.out


def test_live_bad_input(tmp_path, run_cli, sample_trained, sample_default, sample_winter):
    model = sample_default[0]
    assert_bad_input(run_cli("live", sample_trained[0], sample_winter, "--no-serve", "-o", tmp_path / "a.mcap"),
                     "model.mcap", "frame by frame")
    assert_bad_input(run_cli("live", model, tmp_path / "none.mcap", "--no-serve", "-o", tmp_path / "a.mcap"),
                     "none.mcap", "no such file")
    assert_bad_input(run_cli("live", model, "7", "--no-serve", "-o", tmp_path / "a.mcap"), "7", "camera")
    assert_bad_input(run_cli("live", model, sample_winter, "--no-serve"), "--no-serve needs -o")
    assert_bad_input(run_cli("live", model, sample_winter, "--rate", "0"), "--rate")
    assert_bad_input(run_cli("live", model, SAMPLE / "winter", "--gps-topic", "/gps", "--no-serve", "-o",
                             tmp_path / "a.mcap"), "winter", "apply to recordings")
    # A source that breaks mid-run: the run ends with a line naming it, and what was seen is recorded.
    data = sample_winter.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    result = run_cli("live", model, cut, "--rate", "max", "--no-serve", "-o", tmp_path / "kept.mcap")
    assert result.code == 0 and "cut.mcap: damaged or truncated" in result.err, result.err
    assert 0 < len(_messages(tmp_path / "kept.mcap")[MATCH_TOPIC]) < 300
    # A frame that cannot be decoded part-way: one line naming the recording, and the frames before it kept.
    from mcaplace.io import foxglove as fg
    from mcaplace.io.schemas import CompressedImage
    from mcaplace.io.writer import RecordingWriter
    bad = tmp_path / "bad-frame.mcap"
    with RecordingWriter(bad) as out, open_recording(sample_winter) as rec:
        out.protobuf_channel("/camera/image/compressed", CompressedImage)
        for frame in rec.iter_frames():
            data = frame.data if frame.index != 50 else b"\x89PNG not an image"
            out.write("/camera/image/compressed", frame.log_time, fg.compressed_image(frame.log_time, data, "png"))
    result = run_cli("live", model, bad, "--rate", "max", "--no-serve", "-o", tmp_path / "before.mcap")
    assert_bad_input(result, "bad-frame.mcap", "log time 50000000000", "50 frames before it are recorded")
    assert len(_messages(tmp_path / "before.mcap")[MATCH_TOPIC]) == 50
    # The port is taken: one line naming the address.
    import socket
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert_bad_input(run_cli("live", model, sample_winter, "--port", port), f"127.0.0.1:{port}")


RENDER = SHARED / "tools" / "foxglove-view" / "render.sh"


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.skipif(not RENDER.exists() or shutil.which("bash") is None, reason="the shared viewer tool is absent")
def test_a_real_foxglove_viewer_shows_a_live_run(tmp_path, run_cli, sample_default, sample_summer, sample_winter):
    """Studio 1.48 connected to `mcaplace live` over the WebSocket (STRICT: no problem reported): the match
    image, the plots of the answers so far, the log and the map show something."""
    from test_viewer import _what_panels_show  # the file viewer's check of each panel's pixels

    layout = tmp_path / "layout.json"
    assert run_cli("layout", sample_default[1], "-o", layout).code == 0
    proc, url = _start(sample_default[0], sample_winter, "--rate", "4", "--reference", sample_summer, cwd=tmp_path)
    shots = tmp_path / "shots"
    try:
        env = {**os.environ, "STRICT": "1", "SETTLE": "20"}
        done = subprocess.run(["bash", str(RENDER), url.replace("localhost", "127.0.0.1"), str(layout), str(shots)],
                              capture_output=True, text=True, env=env, timeout=540)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=20)
    summary = json.loads(next(shots.glob("*-summary.json")).read_text())
    assert not summary["player_problems_from_console"] and not summary["boot_errors"], summary
    shown = _what_panels_show(next(shots.glob("*-layout.png")), json.loads(layout.read_text()))
    assert shown["Image!match"][0] > 15, shown  # the live query beside its place
    assert shown["Plot!place"][0] > 5 and shown["Plot!confidence"][0] > 5, shown  # the answers so far
    assert "place found" in summary["page_text_after_load"] or "live: model" in summary["page_text_after_load"]
    assert shown["map!route"][2] > 200, shown  # the reference route and the lines to the recognised place
    # The panels show the same frame: the match message's, the place plot's "now" and the image's time (the
    # sample's frame i is at i seconds) differ by at most the frame that arrived while the page was read.
    shows = _frames_shown(summary["page_text_after_load"], layout_topic=json.loads(layout.read_text()))
    assert len(shows) == 3 and max(shows.values()) - min(shows.values()) <= 1, shows


def _frames_shown(text: str, layout_topic: dict) -> dict[str, int]:
    """From a live page's text: the frame the Raw Messages panel's match message is of, the place plot's
    legend value ("query frame", the true place where the traverses are aligned) and the image panel's time."""
    import re

    image = next(c["imageMode"]["imageTopic"] for k, c in layout_topic["configById"].items() if k.startswith("Image!"))
    found = {"message": re.search(r"\nframe_index\s*\n(\d+)\n", text),  # (a no-break space after the key)
             "plot": re.search(r"\nquery frame \(true where aligned\)\n(\d+)\n", text),
             "image": re.search(re.escape(image) + r"\n(\d+)\.\d+\n", text)}
    return {k: int(m.group(1)) for k, m in found.items() if m}


def test_a_long_live_run_holds_memory_that_does_not_grow(sample_default):
    """Online, only the last two frames' motion and novelty are held, and latencies go to a fixed
    histogram: a robot that serves for days holds what it held after a minute."""
    from mcaplace.determinism import blas_one_thread
    from mcaplace.outputs.modelfile import read_model
    from mcaplace.recognition.online import OnlineRecogniser
    from mcaplace.recognition.motion import Recent
    from mcaplace.recognition.tracker import PAST
    from mcaplace.stages.live import Latencies

    model = read_model(sample_default[0])
    engine = OnlineRecogniser(model, keep=False)
    rng = np.random.default_rng(1)
    dim = model.features.pca.components_.shape[1]  # the descriptor's, before PCA
    with blas_one_thread():
        for k in range(400):
            engine.step(rng.standard_normal(dim), k * 10**9)
    motion = engine.engine.pass_.motion  # the hypothesis filter's: its past frames are a ring of PAST
    for seq in (motion.progress, motion.still, motion.dwell):
        assert len(seq) == 400 and len(seq._last) == 2
    assert engine.engine.pass_.past_q.shape[0] == PAST
    assert not engine._rows
    recent = Recent()
    for v in range(5):
        recent.append(v)
    assert (recent[4], recent[3], recent[-1]) == (4, 3, 4)
    with pytest.raises(IndexError):
        recent[2]
    # The latency histogram's percentiles are the exact ones within a bin (10 us).
    seconds = rng.gamma(2.0, 0.002, 5000)
    latency = Latencies()
    for s in seconds:
        latency.add(float(s))
    figures = latency.figures()
    for p in (50, 90, 99):
        exact = np.percentile(seconds, p, method="inverted_cdf") * 1000
        assert abs(figures[f"latency_p{p}_ms"] - exact) <= 0.011, (p, figures, exact)
    assert figures["latency_max_ms"] == round(seconds.max() * 1000, 3) and Latencies().figures() == {}


def test_a_camera_number_beyond_any_device_is_bad_input(tmp_path, run_cli, sample_default):
    assert_bad_input(run_cli("live", sample_default[0], "99999999999999999999", "--no-serve", "-o",
                             tmp_path / "cam.mcap"), "99999999999999999999", "not a camera")


@pytest.mark.slow  # six runs of live, two at a recorded pace: run by .ci/run (python -m pytest -m slow)
@pytest.mark.timeout(300)
def test_the_documented_live_commands_run(tmp_path, sample_default, sample_summer):
    """Every `mcaplace live` line of the README and docs/live.md, as written, in a folder holding what they
    name (model.mcap, summer.mcap, and as winter.mcap and drive.mp4 the sample's first 8 winter frames at
    4 a second, so that "its recorded pace" takes 2 s); a serving run gets `--port 0` (tests run side by
    side), each run's `-o live.mcap` is removed before the next (an output is never overwritten). Camera 0
    is no camera on a test machine: a one-line error naming it."""
    import cv2
    import re
    import shlex

    root = Path(__file__).resolve().parents[1]
    lines = []
    for page in (root / "README.md", root / "docs" / "live.md"):
        for block in re.findall(r"```\n(.*?)```", page.read_text(), re.S):
            lines += [ln.split("  #", 1)[0].strip() for ln in block.splitlines() if ln.startswith("mcaplace live ")]
    assert len(lines) == 6 and {shlex.split(ln)[3] for ln in lines} == {"winter.mcap", "drive.mp4", "0"}
    shutil.copy(sample_default[0], tmp_path / "model.mcap")
    shutil.copy(sample_summer, tmp_path / "summer.mcap")
    frames = sorted((SAMPLE / "winter").glob("*.png"))[:8]
    video = cv2.VideoWriter(str(tmp_path / "drive.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 4.0, (64, 32))
    folder = tmp_path / "first8"
    folder.mkdir()
    for p in frames:
        image = cv2.imread(str(p))
        video.write(cv2.resize(image, (64, 32)))
        shutil.copy(p, folder / p.name)
    video.release()
    assert subprocess.run([PY, "-m", "mcaplace", "convert", str(folder), "-o", str(tmp_path / "winter.mcap"), "--fps",
                           "4", "-q"]).returncode == 0
    for line in lines:
        args = shlex.split(line)[1:] + ([] if "--no-serve" in line else ["--port", "0"])
        r = subprocess.run([PY, "-m", "mcaplace", *args], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        if args[2] == "0":
            if Path("/dev/video0").exists():
                continue  # a machine with a camera would play it until stopped
            assert r.returncode == 2 and r.stderr.strip() == "mcaplace: error: 0: cannot open as a camera or stream", \
                r.stderr
            continue
        assert r.returncode == 0, (line, r.stderr)
        assert "8 frames recognised" in r.stdout, (line, r.stdout)
        if "-o" in args:
            assert len(_messages(tmp_path / "live.mcap")[MATCH_TOPIC]) == 8, line
            (tmp_path / "live.mcap").unlink()

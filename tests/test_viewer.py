"""Every output opens in a real Foxglove viewer (issue #12): schemas in the subset the viewers read, the
recognised place on the map, outcome borders on the images, and a check in the real viewer."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import jsonschema
import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import SAMPLE, SHARED
from mcaplace.io import open_recording
from mcaplace.io.schemas import ImageAnnotations, LocationFix, PoseInFrame, json_schema, json_schema_names, viewer_problems

RENDER = SHARED / "tools" / "foxglove-view" / "render.sh"


def test_every_schema_is_one_the_viewers_read():
    names = json_schema_names()
    assert {"mcaplace.PlaceMatch", "mcaplace.Evaluation", "mcaplace.Segment", "mcaplace.ScaleScores",
            "mcaplace.Odometer"} <= set(names)
    for name in names:
        schema = json_schema(name)
        jsonschema.Draft202012Validator.check_schema(schema)
        assert viewer_problems(schema) == [], name
        assert schema["x-mcaplace-version"] >= 1
    # The checker itself catches what the viewers drop (version 1 of PlaceMatch had all of these).
    bad = {"type": "object", "properties": {
        "answer": {"type": ["integer", "null"]}, "span": {"oneOf": [{"$ref": "#/$defs/span"}, {"type": "null"}]},
        "items": {"type": "array", "items": {"$ref": "#/$defs/x"}}, "n": {"type": "null"}}}
    assert len(viewer_problems(bad)) == 4


def _schemas_in(path: Path) -> dict[str, dict]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {s.name: json.loads(s.data) for s in summary.schemas.values() if s.encoding == "jsonschema"}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    from mcaplace.cli import main

    out = tmp_path_factory.mktemp("viewer") / "demo"
    assert main(["demo", "-o", str(out), "-q"]) == 0
    return out


def test_what_is_written_validates_and_stays_in_the_subset(demo_run):
    for name in ("model.mcap", "matches.mcap", "report/report.mcap"):
        schemas = _schemas_in(demo_run / name)
        assert schemas, name
        for schema in schemas.values():
            assert viewer_problems(schema) == []
        with open_recording(demo_run / name) as rec:
            for c in rec.channels():
                if c.message_encoding != "json":
                    continue
                assert c.metadata["schema_version"] == str(schemas[c.schema_name]["x-mcaplace-version"])
                for k, (_, _, m) in enumerate(rec.iter_messages([c.topic])):
                    if k % 29 == 0:
                        jsonschema.validate(json.loads(m.data), schemas[c.schema_name])


def test_the_map_shows_where_the_query_is_recognised(demo_run):
    with open_recording(demo_run / "matches.mcap") as rec:
        matches = {m.log_time: json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/match"])}
        fixes = [(m.log_time, LocationFix.FromString(m.data)) for _, _, m in rec.iter_messages(["/mcaplace/match/location"])]
        assert "/gps" in rec.topics()  # the query's own track, beside it
    answered = [t for t, m in matches.items() if m["place_frame"] >= 0]
    assert fixes and [t for t, _ in fixes] == answered
    for t, fix in fixes:
        assert (fix.latitude, fix.longitude) == (matches[t]["place_latitude"], matches[t]["place_longitude"])


def test_an_odometry_reference_gives_poses_in_its_frame(tmp_path, run_cli):
    odo = tmp_path / "odo.csv"
    odo.write_text("frame_index,x,y,yaw\n" + "".join(f"{i},{i * 2.0},{np.sin(i / 9):.4f},0\n" for i in range(300)))
    out = tmp_path / "out"
    r = run_cli("run", SAMPLE / "summer", SAMPLE / "winter", "-o", out, "--fps", "1", "--odometry", odo,
                "--scales", "10,20", "--grid", "coarse", "-q")
    assert r.code == 0, r.err
    with open_recording(out / "matches.mcap") as rec:
        poses = [PoseInFrame.FromString(m.data) for _, _, m in rec.iter_messages(["/mcaplace/match/pose"])]
        msgs = [json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/match"])]
    assert poses and all(p.frame_id == "odom" for p in poses)
    placed = [m for m in msgs if m["place_frame"] >= 0]
    assert [p.pose.position.x for p in poses] == [m["place_x"] for m in placed]
    assert all(m["place_x"] == 2.0 * m["place_frame"] for m in placed)
    # No GPS: the layout shows the poses in 3D (the query's and the recognised one), following the robot's
    # frame, and the report carries them (it opens alone).
    layout = _panels(json.loads((out / "mcaplace-layout.json").read_text()))
    scene = layout["3D!poses"]
    assert "map!route" not in layout and scene["followTf"] == "base_link" and scene["followMode"] == "follow-pose"
    assert {"/mcaplace/match/pose", "/odom/pose"} <= set(scene["topics"])
    with open_recording(out / "report" / "report.mcap") as rec:
        assert {"/mcaplace/match/pose", "/odom/pose", "/tf"} <= set(rec.topics())


def test_outcomes_are_borders_sized_to_the_image(demo_run):
    def first(path, topic):
        with open_recording(path) as rec:
            return [ImageAnnotations.FromString(m.data) for _, _, m in rec.iter_messages([topic])]

    def colour(a):
        c = a.points[0].outline_color
        return round(c.r, 2), round(c.g, 2), round(c.b, 2)

    match = first(demo_run / "matches.mcap", "/mcaplace/match/annotations")
    evaluation = first(demo_run / "report" / "report.mcap", "/mcaplace/evaluation/annotations")
    assert len(match) == len(evaluation) == 300
    for a in match + evaluation:
        (loop,) = a.points
        assert loop.type == loop.LINE_LOOP and len(loop.points) == 4
        assert max(p.x for p in loop.points) < 64 and max(p.y for p in loop.points) < 32  # inside 64x32 frames
        assert all(t.font_size <= 32 / 8 for t in a.texts)  # a tenth of the image height, not 10 px
    # Each evaluation border has its frame's outcome's colour: one colour per outcome, as many as occur.
    table = pq.read_table(demo_run / "report" / "per_query.parquet").to_pydict()
    outcome = ["no_match" if p < 0 else "tp" if ok else "fp"
               for p, ok in zip(table["mcaplace_place"], table["mcaplace_correct"])]
    by_outcome: dict[str, set] = {}
    for o, a in zip(outcome, evaluation):
        by_outcome.setdefault(o, set()).add(colour(a))
    assert all(len(c) == 1 for c in by_outcome.values())
    assert len(set.union(*by_outcome.values())) == len(by_outcome)


def _panel_boxes(tree, box, out):
    """Each panel's rectangle (x0, y0, x1, y1) from the layout's splits."""
    if isinstance(tree, str):
        out[tree] = box
        return out
    x0, y0, x1, y1 = box
    f = tree["splitPercentage"] / 100
    if tree["direction"] == "row":
        xm = x0 + (x1 - x0) * f
        _panel_boxes(tree["first"], (x0, y0, xm, y1), out)
        _panel_boxes(tree["second"], (xm, y0, x1, y1), out)
    else:
        ym = y0 + (y1 - y0) * f
        _panel_boxes(tree["first"], (x0, y0, x1, ym), out)
        _panel_boxes(tree["second"], (x0, ym, x1, y1), out)
    return out


def _layout_box(im: np.ndarray) -> tuple[float, float, float, float]:
    """Where the layout's panels are in a screenshot: right of the viewer's own sidebar (its edge, the one
    column of one colour from top to bottom; 425 px at 1920 x 1080, 420 at 1280 x 720) and above its
    playback bar (the first row of one colour across the panels)."""
    h, w = im.shape[:2]
    c = im.astype(int)
    flat_cols = np.flatnonzero(c[100:h - 150].std(axis=0).sum(-1) < 1)
    flat_rows = np.flatnonzero(c[:, 500:w - 50].std(axis=1).sum(-1) < 1)
    left = next((x for x in flat_cols if 300 <= x < 0.5 * w), 0.2215 * w)
    bottom = next((y for y in flat_rows if y >= h - 150), 0.928 * h)
    return float(left), 0.0, float(w), float(bottom)


def _words_fit(png: Path, layout: dict, panel: str) -> tuple[int, int, int, int] | None:
    """The margins (left, top, right, bottom, px) round an Indicator's words in its panel of the screenshot
    (dark pixels below its title bar), or None if it shows none: a word cut by the panel's edge has 0."""
    import cv2

    im = cv2.imread(str(png))
    x0, y0, x1, y1 = (int(round(v)) for v in _panel_boxes(layout["layout"], _layout_box(im), {})[panel])
    body = im[y0 + 30:y1 - 1, x0 + 1:x1 - 1]
    ys, xs = np.nonzero(body.max(axis=2) < 90)
    if not len(ys):
        return None
    return int(xs.min()), int(ys.min()), int(body.shape[1] - 1 - xs.max()), int(body.shape[0] - 1 - ys.max())


def _what_panels_show(png: Path, layout: dict) -> dict[str, tuple[float, float, int]]:
    """Per panel of the screenshot: the spread of its grey levels (an empty panel is flat, about 3), its mean
    saturation (a coloured verdict), and how many pixels have a map line's colour."""
    import cv2

    im = cv2.imread(str(png))
    boxes = _panel_boxes(layout["layout"], _layout_box(im), {})
    lines = np.array([[51, 217, 26], [255, 140, 38], [26, 26, 242], [178, 178, 51]], float)  # BGR: green, blue, red, teal route
    out = {}
    for panel, (x0, y0, x1, y1) in boxes.items():
        c = im[int(y0 + 28 + (y1 - y0) * 0.02):int(y1 - (y1 - y0) * 0.02), int(x0 + (x1 - x0) * 0.03):int(x1 - (x1 - x0) * 0.03)]
        near = (np.linalg.norm(c[:, :, None, :].astype(float) - lines[None, None], axis=-1) < 60).any(-1)
        out[panel] = (float(cv2.cvtColor(c, cv2.COLOR_BGR2GRAY).std()),
                      float((c.max(2).astype(int) - c.min(2)).mean()), int(near.sum()))
    return out


@pytest.mark.slow
@pytest.mark.timeout(1500)
@pytest.mark.skipif(not RENDER.is_file(), reason="../shared/tools/foxglove-view not present")
def test_the_demo_opens_in_a_real_foxglove_viewer_and_every_panel_shows_something(demo_run, tmp_path):
    """Each file with its own layout, in the real viewer: no problem reported, and in the screenshot every
    panel holds something (issue #22: a check that only counted problems missed empty panels)."""
    for name, layout_name in (("report/report.mcap", "mcaplace-layout.json"), ("matches.mcap", "matches-layout.json"),
                              ("model.mcap", "model-layout.json")):
        shots = tmp_path / Path(name).stem
        layout_file = demo_run / layout_name
        run = subprocess.run(["bash", str(RENDER), str(demo_run / name), str(layout_file), str(shots)],
                             env={**os.environ, "STRICT": "1"}, capture_output=True, text=True, timeout=900)
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
        stem = Path(name).stem
        summary = json.loads((shots / f"{stem}-summary.json").read_text())
        assert not summary["player_problems_from_console"] and not summary["boot_errors"], summary
        text = summary["page_text_after_load"]
        assert not [w for w in ("Waiting for", "Unknown panel", "No data") if w in text], text[:2000]
        for kind in ("layout", "problems"):
            png = shots / f"{stem}-{kind}.png"
            assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"
        shown = _what_panels_show(shots / f"{stem}-layout.png", json.loads(layout_file.read_text()))
        for panel, (spread, saturation, line_pixels) in shown.items():
            kind = panel.split("!")[0]
            if kind == "Image":
                assert spread > 15, (name, panel, spread)  # a picture, not the empty panel (about 3)
            elif kind == "Indicator":
                assert saturation > 100, (name, panel, saturation)  # the verdict's colour fills it
            elif kind == "map":
                assert line_pixels > 200, (name, panel, line_pixels)  # the lines from query to recognised place
            else:
                assert spread > 5, (name, panel, spread)  # lines or text


def _middle(png: Path, layout: dict, panel: str, centre: float, skip_left: int = 0) -> np.ndarray:
    """A panel's middle in the screenshot (BGR): `centre` of it each way, below its title bar, less
    `skip_left` pixels of legend."""
    import cv2

    im = cv2.imread(str(png))
    x0, y0, x1, y1 = _panel_boxes(layout["layout"], _layout_box(im), {})[panel]
    y0, x0 = y0 + 28, x0 + skip_left  # the panel's title bar; the legend
    cx, cy, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * centre / 2, (y1 - y0) * centre / 2
    return im[int(cy - hh):int(cy + hh), int(cx - hw):int(cx + hw)]


def _colour_pixels(png: Path, layout: dict, panel: str, hex_colour: str, centre: float = 1.0, skip_left: int = 0) -> int:
    """How many pixels of a panel of the screenshot (its middle `centre` share each way, less `skip_left`
    pixels of legend) have this colour's hue, saturated: Studio draws a series' line darker or lighter than
    its legend's swatch, never in another hue."""
    import cv2

    c = cv2.cvtColor(_middle(png, layout, panel, centre, skip_left), cv2.COLOR_BGR2HSV).astype(int)
    rgb = np.uint8([[[int(hex_colour[5:7], 16), int(hex_colour[3:5], 16), int(hex_colour[1:3], 16)]]])
    hue = int(cv2.cvtColor(rgb, cv2.COLOR_BGR2HSV)[0, 0, 0])
    near = np.minimum(np.abs(c[..., 0] - hue), 180 - np.abs(c[..., 0] - hue)) <= 8
    return int((near & (c[..., 1] > 100) & (c[..., 2] > 60)).sum())


def _tinted_share(png: Path, layout: dict, panel: str, centre: float) -> float:
    """The share of a panel's middle (`centre` each way) that is light and a little green: the map's grey
    under the translucent disc of the true place (Studio fills an accuracy disc at 0.2 opacity)."""
    c = _middle(png, layout, panel, centre).astype(int)
    b, g, r = c[..., 0], c[..., 1], c[..., 2]
    return float(((g - np.maximum(r, b) >= 6) & (g - np.maximum(r, b) <= 60) & (c.min(-1) > 120)).mean())


def test_the_verdicts_are_coloured_by_the_state_panel_as_everywhere_else():
    """Studio's State Transitions panel colours a string by string-hash modulo its 29 colours (grey, then
    its 7 line colours and their three tetrad turns): each verdict's words must land on its own colour."""
    from mcaplace.outputs.channels import VERDICTS

    def string_hash(text: str) -> int:  # the npm package string-hash, as Studio 1.48 bundles it
        h = 5381
        for ch in reversed(text):
            h = ((h * 33) ^ ord(ch)) & 0xFFFFFFFF
        return h

    palette = {0: "grey", 22: "green", 18: "red", 13: "pink", 19: "orange"}
    want = {"tp": "green", "fp": "red", "fp_unsure": "pink", "no_match": "orange", "no_coherent": "orange",
            "no_truth": "grey"}
    assert {k: palette.get(string_hash(v) % 29) for k, v in VERDICTS.items()} == want


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.skipif(not RENDER.is_file(), reason="../shared/tools/foxglove-view not present")
def test_a_wrong_answer_is_explained_in_the_real_viewer(tmp_path, run_cli):
    """At the first wrong answer of the paper's method on the sample (most answers wrong: the lines part),
    in Studio 1.48, the report alone (what `run` writes): every plotted series draws (its own colour in its
    plot), the verdict reads whole, the true place's image is beside the answer, and the map shows lines at
    the query's fix (it follows it)."""
    from mcaplace.outputs.layouts import BLUE, GREEN, RED, hex_colour
    from mcaplace.outputs.channels import ROUTE_COLOUR

    sample = Path(__file__).parent / "data" / "nordland"
    out = tmp_path / "paper"
    r = run_cli("run", sample / "summer", sample / "winter", "-o", out, "--config", "paper", "--scales", "10,20,40",
                "--fps", "1", "--gps", sample / "gps.csv", "-q")
    assert r.code == 0, r.err
    report = out / "report" / "report.mcap"
    with open_recording(report) as rec:
        first_wrong = int(rec.metadata()["mcaplace.report"]["first_wrong_time_ns"])
    assert first_wrong >= 0
    when = f"1970-01-01T00:00:{first_wrong / 1e9:09.6f}Z" if first_wrong < 60e9 else \
        f"1970-01-01T00:{int(first_wrong // 60e9):02d}:{first_wrong / 1e9 % 60:09.6f}Z"
    shots = tmp_path / "shots"
    layout_file = out / "mcaplace-layout.json"
    run = subprocess.run(["bash", str(RENDER), str(report), str(layout_file), str(shots)],
                         env={**os.environ, "STRICT": "1", "TIME": when}, capture_output=True, text=True, timeout=800)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    layout = json.loads(layout_file.read_text())
    png = shots / "report-layout.png"
    text = json.loads((shots / "report-summary.json").read_text())["page_text_after_load"]
    assert "WRONG" in text and ("unsure" in text or "WRONG\nunsure" not in text), text[:3000]
    for panel, colour, least in (("Plot!place", BLUE, 150), ("Plot!place", GREEN, 150), ("Plot!error", RED, 100),
                                 ("Plot!confidence", BLUE, 100)):
        assert _colour_pixels(png, layout, panel, colour, skip_left=200) >= least, (panel, colour)
    assert _what_panels_show(png, layout)["Image!answer"][0] > 15  # the query, its answer and the true place
    # Following the query: lines (the route, the answer's) pass near the middle of the map, the wrong answer's
    # leaving it (on top of the route), from inside the true place's disc (a green tint on the grey map).
    near = sum(_colour_pixels(png, layout, "map!route", c, centre=0.4) for c in (hex_colour(ROUTE_COLOUR), GREEN, RED))
    assert near > 20 and _colour_pixels(png, layout, "map!route", RED, centre=0.2) > 50, near
    assert _tinted_share(png, layout, "map!route", centre=0.4) > 0.4
    # The verdict's words whole in their panel (its two lines were cut at the bottom at 1280 x 720).
    small = tmp_path / "small"
    run = subprocess.run(["bash", str(RENDER), str(report), str(layout_file), str(small)], capture_output=True, text=True,
                         env={**os.environ, "STRICT": "1", "TIME": when, "WIDTH": "1280", "HEIGHT": "720"}, timeout=800)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    for shot in (png, small / "report-layout.png"):
        margins = _words_fit(shot, layout, "Indicator!verdict")
        assert margins is not None and min(margins) >= 3, (shot, margins)


# -- real times where the source has them -------------------------------------------------------------------
def _exif_jpeg(path: Path, when: str, offset: str | None = None) -> None:
    from PIL import Image

    image = Image.fromarray(np.full((32, 64, 3), 120, np.uint8))
    exif = Image.Exif()
    sub = exif.get_ifd(0x8769)
    sub[0x9003] = when
    if offset:
        sub[0x9011] = offset
    image.save(path, exif=exif)


def test_image_folder_times_start_at_the_exif_time(tmp_path, run_cli):
    from mcaplace.tracks import parse_time_ns

    folder = tmp_path / "photos"
    folder.mkdir()
    _exif_jpeg(folder / "a.jpg", "2024:05:01 12:00:00", "+02:00")
    _exif_jpeg(folder / "b.jpg", "2024:05:01 12:00:07", "+02:00")
    out = tmp_path / "o.mcap"
    assert run_cli("convert", folder, "-o", out, "--fps", "2").code == 0
    with open_recording(out) as rec:
        times = rec.message_times("/camera/image/compressed")
    assert times[0] == parse_time_ns("2024-05-01T10:00:00Z") and times[1] - times[0] == 500_000_000
    info = run_cli("info", out).out
    assert "times from: 2 frame/s; start: EXIF DateTimeOriginal of a.jpg" in info and "2024-05-01T10:00:00" in info
    # --start-time wins; copies of the files give the same outputs (file times are never read).
    os.utime(folder / "a.jpg", (0, 0))
    again = tmp_path / "again.mcap"
    assert run_cli("convert", folder, "-o", again, "--fps", "2").code == 0
    with open_recording(again) as rec:
        assert np.array_equal(rec.message_times("/camera/image/compressed"), times)


def test_video_times_start_at_its_creation_time(tmp_path, run_cli):
    import cv2
    import struct

    from mcaplace.tracks import parse_time_ns

    video = tmp_path / "v.mp4"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 5, (64, 48))
    for i in range(6):
        w.write(np.full((48, 64, 3), 40 * i, np.uint8))
    w.release()
    data = bytearray(video.read_bytes())
    at = data.find(b"mvhd") + 8  # version/flags, then creation_time (seconds since 1904, UTC)
    seconds = (parse_time_ns("2023-07-14T06:30:00Z") // 10**9) + 2_082_844_800
    data[at:at + 4] = struct.pack(">I", seconds)
    video.write_bytes(bytes(data))
    out = tmp_path / "v.mcap"
    r = run_cli("convert", video, "-o", out)
    assert r.code == 0, r.err
    with open_recording(out) as rec:
        times = rec.message_times("/camera/image/compressed")
    assert times[0] == parse_time_ns("2023-07-14T06:30:00Z")
    assert "the video's creation time" in run_cli("info", out).out


# -- the viewer explains (issue #22) ------------------------------------------------------------------------
def _panels(layout: dict) -> dict[str, dict]:
    return layout["configById"]


def test_each_kind_of_file_has_a_layout_naming_its_own_topics(demo_run, tmp_path, run_cli):
    from mcaplace.outputs.layouts import layout_for

    with open_recording(demo_run / "report" / "report.mcap") as rec:
        report_topics = set(rec.topics())
    # The demo's layout (its report carries the matches) is the one shipped with the tool.
    shipped = json.loads((Path(__file__).parents[1] / "tools" / "foxglove" / "mcaplace.json").read_text())
    assert json.loads((demo_run / "mcaplace-layout.json").read_text()) == shipped
    for name, kind_panels in (("model-layout.json", {"Plot", "RawMessages", "Image", "map"}),
                              ("matches-layout.json", {"Image", "Plot", "map", "RawMessages", "RosOut"}),
                              ("mcaplace-layout.json", {"Image", "Plot", "map", "RawMessages", "RosOut", "Indicator",
                                                        "StateTransitions"})):
        layout = json.loads((demo_run / name).read_text())
        assert {k.split("!")[0] for k in _panels(layout)} == kind_panels, name
    report = _panels(shipped)
    from mcaplace.outputs.channels import VERDICTS, VERDICT_WORDS
    assert report["Indicator!verdict"]["path"] == "/mcaplace/evaluation.verdict"
    assert {r["rawValue"]: r["label"] for r in report["Indicator!verdict"]["rules"]} == \
        {VERDICTS[k]: VERDICT_WORDS[k] for k in VERDICTS}
    # Every line of an Indicator's words fits its panel (Studio 1.48 draws one large font, no wrapping).
    assert max(len(line) for w in VERDICT_WORDS.values() for line in w.split("\n")) <= 7
    assert report["Image!pr"]["imageMode"]["imageTopic"] in report_topics  # the PR picture has a panel
    # One image of the answer: the query, its answer and the true place; the query is not shown twice.
    assert report["Image!answer"]["imageMode"]["imageTopic"] == "/mcaplace/evaluation/image" in report_topics
    assert "Image!camera" not in report and "Image!match" not in report
    # The report opens alone: every topic its layout names is its own.
    named = {q["value"].split(".")[0] for p in report.values() if "paths" in p for q in p["paths"]
             if q["value"].startswith("/")}
    assert named <= report_topics and report["Indicator!verdict"]["path"].split(".")[0] in report_topics
    # The map follows the query's GPS at street level; the plots run against time (Studio draws "now").
    assert report["map!route"]["followTopic"] == "/gps" and report["map!route"]["zoomLevel"] >= 14
    assert abs(report["map!route"]["center"]["lat"] - 65) < 1
    plots = [v for k, v in report.items() if k.startswith("Plot!")]
    assert plots and all(p["xAxisVal"] == "timestamp" for p in plots)
    # The truth line is a field of its own (Studio 1.48 draws nothing for a filtered path such as
    # /mcaplace/match{frame_index>=0}.frame_index), and the threshold a reference line.
    paths = {q["value"] for p in plots for q in p["paths"]}
    assert "/mcaplace/evaluation.true_frame" in paths and "0.5" in paths and not any("{" in q for q in paths)
    # A query whose camera has another topic, without the match image: the camera panel names it.
    odd = tmp_path / "odd.mcap"
    from mcaplace.io.writer import RecordingWriter
    with open_recording(demo_run / "matches.mcap") as rec, RecordingWriter(odd) as out:
        out.copy_channels(rec, exclude={"/mcaplace/match/image"},
                          rename={"/camera/image/compressed": "/front/image_raw/compressed"})
        out.copy_records(rec)
    assert _panels(layout_for([odd]))["Image!camera"]["imageMode"]["imageTopic"] == "/front/image_raw/compressed"
    # The command writes one for any files mcaplace wrote, and refuses others.
    r = run_cli("layout", demo_run / "matches.mcap", demo_run / "report" / "report.mcap", "-o", tmp_path / "l.json", "-q")
    assert r.code == 0, r.err
    assert "Indicator!verdict" in _panels(json.loads((tmp_path / "l.json").read_text()))
    from conftest import assert_bad_input
    assert_bad_input(run_cli("layout", demo_run / "reference.mcap", "-o", tmp_path / "x.json"), "reference.mcap",
                     "not a file mcaplace wrote")
    assert_bad_input(run_cli("layout", demo_run / "model.mcap", "-o", tmp_path / "l.json"), "exists")


def test_the_report_explains_each_answer(demo_run):
    from mcaplace.io.schemas import CompressedImage, GeoJSON, Log

    report = demo_run / "report" / "report.mcap"
    with open_recording(report) as rec:
        ev = {m.log_time: json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/evaluation"])}
        lines = {c.topic: [(m.log_time, json.loads(GeoJSON.FromString(m.data).geojson)) for _, _, m in
                           rec.iter_messages([c.topic])] for c in rec.channels() if "place_line" in c.topic}
        borders = [ImageAnnotations.FromString(m.data) for _, _, m in
                   rec.iter_messages(["/mcaplace/evaluation/annotations"])]
        answers = [CompressedImage.FromString(m.data) for _, _, m in rec.iter_messages(["/mcaplace/evaluation/image"])]
        logs = [(m.log_time, Log.FromString(m.data).message) for _, _, m in rec.iter_messages(["/mcaplace/log"])]
        t0 = min(ev)
    # A line per answered frame from the query's fix to the recognised place, on its outcome's topic; every
    # frame, the other topics have none (the Map draws a topic's latest message as the moment's).
    by_outcome = {"correct": "tp", "wrong": "fp", "no_truth": "no_truth"}
    for topic, items in lines.items():
        if topic.startswith("/mcaplace/evaluation/place_line/"):
            assert [t for t, _ in items] == sorted(ev)
            for t, feature in items:
                if ev[t]["outcome"] == by_outcome[topic.rsplit("/", 1)[1]]:
                    assert feature["geometry"]["type"] == "LineString" and len(feature["geometry"]["coordinates"]) == 2
                else:
                    assert feature == {"type": "FeatureCollection", "features": []}
    drawn = [f for k, v in lines.items() if k.startswith("/mcaplace/evaluation/") for _, f in v if f["type"] == "Feature"]
    assert len(drawn) == sum(e["place_frame"] >= 0 for e in ev.values())
    # In matches.mcap too (neutral), carried here: one per frame with a place, none at a frame without.
    match_lines = {t: f["type"] for t, f in lines["/mcaplace/match/place_line"]}
    assert sorted(match_lines) == sorted(ev)
    assert sum(v == "Feature" for v in match_lines.values()) == sum(e["place_frame"] >= 0 for e in ev.values()) > 250
    # The camera framed by outcome inside match's border, sized to it; the answer image (query, answer, true
    # place, each at the panel's height) per frame; the verdict at the start of the file.
    assert len(borders) == 300 and all(max(p.y for p in b.points[0].points) < 32 for b in borders)
    import cv2
    shapes = {cv2.imdecode(np.frombuffer(a.data, np.uint8), cv2.IMREAD_COLOR).shape for a in answers}
    assert len(answers) == 300 and len(shapes) == 1 and next(iter(shapes))[0] == 18 + 64  # caption, frames
    assert any(t == t0 and "R@1" in text and "correct" in text for t, text in logs)


def test_the_report_says_where_the_answer_should_have_been(demo_run):
    """Each frame's evaluation names the true reference frame, the error in frames and metres, the verdict
    in words (a wrong answer split by its confidence) and the distance travelled; the true place's image
    is beside the answer's (issue #33)."""
    from mcaplace.outputs.channels import UNSURE, VERDICTS
    from mcaplace.tracks import haversine

    with open_recording(demo_run / "report" / "report.mcap") as rec:
        ev = [json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/evaluation"])]
        truth_images = sum(1 for _ in rec.iter_messages(["/mcaplace/evaluation/image"]))
    gps = np.loadtxt(Path(__file__).parent / "data" / "nordland" / "gps.csv", delimiter=",", skiprows=1, usecols=(1, 2))
    assert truth_images == len(ev) == 300
    words = {"tp": {VERDICTS["tp"]}, "fp": {VERDICTS["fp"], VERDICTS["fp_unsure"]}, "no_match": {VERDICTS["no_match"]}}
    along = np.concatenate([[0.0], np.cumsum(haversine(gps[:-1, 0], gps[:-1, 1], gps[1:, 0], gps[1:, 1]))])
    travelled = [e["travelled_m"] for e in ev]
    assert travelled[0] == 0 and np.all(np.diff(travelled) >= 0) and travelled[-1] > 1000
    for e in ev:
        assert e["verdict"] in words[e["outcome"]]
        if e["outcome"] == "fp":
            assert (e["verdict"] == VERDICTS["fp_unsure"]) == (e["confidence"] < UNSURE)
        # Index truth with +-2 frames: the true frame is the query's own, within the tolerance.
        assert abs(e["true_frame"] - e["frame_index"]) <= 2
        if e["place_frame"] >= 0:
            assert e["true_frame"] == e["place_frame"] - e["error_frames"]
            # Along the route (the reference's distances are its GPS track's): a far answer is that far
            # by the way the route runs, not as the crow flies.
            assert e["error_m"] == pytest.approx(abs(along[e["place_frame"]] - along[e["true_frame"]]), abs=0.01)
        else:
            assert "error_m" not in e and "error_frames" not in e


def test_the_map_marks_the_true_place_and_draws_wrong_answers_on_top(demo_run):
    """The true place of each frame as a fix with the tolerance as its accuracy (Studio 1.48 draws the one
    of the moment in a disc of that radius: a line ending outside it is wrong), and the map's topics named
    so that 1.48, which draws them in name order, puts the route under the lines and wrong lines on top."""
    from mcaplace.outputs.channels import EVALUATION_LINE_TOPICS, EVALUATION_TRUTH_TOPIC, PLACE_LINE_TOPIC, ROUTE_TOPIC
    from mcaplace.tracks import haversine

    gps = np.loadtxt(Path(__file__).parent / "data" / "nordland" / "gps.csv", delimiter=",", skiprows=1, usecols=(1, 2))
    along = np.concatenate([[0.0], np.cumsum(haversine(gps[:-1, 0], gps[:-1, 1], gps[1:, 0], gps[1:, 1]))])
    with open_recording(demo_run / "report" / "report.mcap") as rec:
        ev = {m.log_time: json.loads(m.data) for _, _, m in rec.iter_messages(["/mcaplace/evaluation"])}
        discs = [(m.log_time, LocationFix.FromString(m.data)) for _, _, m in rec.iter_messages([EVALUATION_TRUTH_TOPIC])]
    assert len(discs) == len(ev) == 300
    for t, fix in discs:
        truth = ev[t]["truth"]  # index truth: the query's own frame +-2, clipped at the route's ends
        middle = truth[len(truth) // 2]
        assert (fix.latitude, fix.longitude) == tuple(gps[middle])
        assert fix.position_covariance_type == LocationFix.DIAGONAL_KNOWN
        radius = max(abs(along[f] - along[middle]) for f in truth)
        assert fix.position_covariance[0] == fix.position_covariance[4] == pytest.approx(radius ** 2, rel=1e-6)
    drawn = sorted([ROUTE_TOPIC, EVALUATION_TRUTH_TOPIC, PLACE_LINE_TOPIC, *EVALUATION_LINE_TOPICS.values()])
    assert drawn[0] == ROUTE_TOPIC and drawn[1] == EVALUATION_TRUTH_TOPIC
    assert drawn.index(EVALUATION_LINE_TOPICS["fp"]) > max(drawn.index(t) for t in EVALUATION_LINE_TOPICS.values()
                                                          if t != EVALUATION_LINE_TOPICS["fp"])
    layout = json.loads((demo_run / "mcaplace-layout.json").read_text())["configById"]["map!route"]
    assert {ROUTE_TOPIC, EVALUATION_TRUTH_TOPIC, *EVALUATION_LINE_TOPICS.values()} <= set(layout["topicColors"])


def test_every_file_is_in_log_time_order(demo_run):
    """Match streams between the query's messages, not after them (readers need not seek back)."""
    from mcap.reader import make_reader

    for name in ("matches.mcap", "report/report.mcap", "model.mcap", "reference.mcap"):
        with open(demo_run / name, "rb") as f:
            times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
        assert times and times == sorted(times), name

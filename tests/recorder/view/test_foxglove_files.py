"""deploy/foxglove: the layout names the viewing channels as recorder.view.foxglove writes
them, and scene_png.py draws a log's /scene of one step."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import matplotlib.image

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.view.foxglove import EVENTS_TOPIC, FRAME, METRICS_SCHEMA, METRICS_TOPIC, SCENE_TOPIC

FOXGLOVE = Path(__file__).resolve().parents[3] / "deploy" / "foxglove"


def panels(node) -> list[str]:
    """The panel ids of a layout tree, left to right."""
    if isinstance(node, str):
        return [node]
    return panels(node["first"]) + panels(node["second"])


def test_the_layout_shows_the_viewing_channels():
    layout = json.loads((FOXGLOVE / "layout.json").read_text())
    ids = panels(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"])  # every panel placed, none missing
    kinds = {i.split("!")[0]: layout["configById"][i] for i in ids}
    scene = kinds["3D"]
    assert scene["topics"] == {SCENE_TOPIC: {"visible": True}}
    camera = scene["cameraState"]
    assert camera["perspective"] is False and camera["phi"] == 0  # top-down, orthographic
    assert scene["followTf"] == FRAME
    assert kinds["RosOut"]["topicToRender"] == EVENTS_TOPIC
    plotted = [p["value"] for i in ids if i.startswith("Plot!")
               for p in layout["configById"][i]["paths"]]  # fmt: skip
    assert plotted and all(p.startswith(METRICS_TOPIC + ".") for p in plotted)
    fields = {p.removeprefix(METRICS_TOPIC + ".") for p in plotted}
    assert fields <= set(METRICS_SCHEMA["properties"])
    assert {"pred_mean", "pred_max", "achievement", "beta"} <= fields


def test_scene_png_draws_one_step_of_a_log(tmp_path):
    spec = importlib.util.spec_from_file_location("scene_png", FOXGLOVE / "scene_png.py")
    scene_png = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scene_png)
    config = RunConfig(run_id="png", n_agents=4, steps=120, method=2, beta="constant")
    run_inproc(config, tmp_path / "run.mcap")
    k, scene = scene_png.scene_at(tmp_path / "run.mcap", 110)
    assert k == 110 and len(scene.entities) == 5
    assert scene_png.main([str(tmp_path / "run.mcap"), "--step", "110",
                           "--out", str(tmp_path / "s.png")]) == 0  # fmt: skip
    image = matplotlib.image.imread(tmp_path / "s.png")
    assert image.shape[0] > 400 and image.shape[1] > 400
    assert image[..., :3].std() > 0.05  # something is drawn

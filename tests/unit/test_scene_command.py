"""``pdmp scene show|list|mbm-count`` through the console-script entry point."""

from __future__ import annotations

import json

from pdmp_services.cli import main


def test_show_json_and_png(tmp_path, capsys):
    js, png = tmp_path / "d.json", tmp_path / "d.png"
    assert main(["scene", "show", "divider", "--robot", "panda", "--json", str(js), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "start valid: True" in out and "straight segment valid: False" in out
    info = json.loads(js.read_text())
    for key in ("scene", "robot", "obstacles", "start", "goal", "start_valid", "goal_valid", "straight_line_valid"):
        assert key in info
    assert info["scene"] == "divider" and info["robot"] == "panda"
    assert info["start_valid"] is True and info["goal_valid"] is True and info["straight_line_valid"] is False
    assert len(info["start"]) == 7 and any(o["name"] == "divider" for o in info["obstacles"])
    pair = info["straight_line_collision"]["pair"]
    assert len(pair) == 2 and pair[0].startswith("panda_")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_show_yaml_file(tmp_path, capsys):
    p = tmp_path / "one.yaml"
    p.write_text(
        "name: one\nobstacles:\n  - {name: ball, shape: sphere, size: [0.1], position: [0.5, 0, 0.5]}\n"
        "queries:\n  ur5: {start: [0, -1.5, 1.5, 0, 0, 0], goal: [3.0, -1.5, 1.5, 0, 0, 0]}\n"
    )
    js = tmp_path / "one.json"
    assert main(["scene", "show", str(p), "--robot", "ur5", "--json", str(js)]) == 0
    info = json.loads(js.read_text())
    assert info["scene"] == "one" and info["start"] == [0, -1.5, 1.5, 0, 0, 0]
    assert isinstance(info["straight_line_valid"], bool)


def test_unknown_scene_and_robot(capsys):
    assert main(["scene", "show", "kitchen"]) == 2
    assert "divider, cupboard, lab" in capsys.readouterr().err
    assert main(["scene", "show", "divider", "--robot", "kuka"]) == 2
    assert "unknown robot 'kuka'" in capsys.readouterr().err


def test_list(capsys):
    assert main(["scene", "list"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in ("divider", "cupboard", "lab"))


def test_mbm_count_single_set(mbm_dir, tmp_path, capsys):
    js = tmp_path / "mbm.json"
    assert main(["scene", "mbm-count", "--problems", str(mbm_dir / "box"), "--json", str(js)]) == 0
    rows = json.loads(js.read_text())["sets"]
    assert rows[0]["set"] == "box" and rows[0]["problems"] == 100 and rows[0]["valid"] == 100

"""The docs live in the repo: no broken or outside relative link in README.md or docs/, and the example runs."""

from __future__ import annotations

import subprocess
import sys

from tests.check_links import REPO, broken, main, markdown_files


def test_readme_and_docs_have_no_broken_relative_link():
    files = markdown_files([REPO / "README.md", REPO / "docs"])
    assert REPO / "README.md" in files and REPO / "docs" / "architecture.md" in files
    assert [p for f in files for p in broken(f)] == []


def test_the_checker_finds_missing_and_outside_targets(tmp_path):
    (tmp_path / "there.md").write_text("x")
    page = tmp_path / "page.md"
    page.write_text("[ok](there.md#part) [gone](missing.md) ![img](pic.png) [web](https://example.org/x)\n"
                    "[out](../../shared/DESIGN.md) `[code](nothing.md)` [anchor](#top)\n"
                    "```\n[fenced](nope.md)\n```\n[ref]: also-missing.md\n<img src=\"gone.svg\">\n")
    found = broken(page, root=tmp_path)
    assert found == [f"{page}: link 'missing.md': no such file", f"{page}: link 'pic.png': no such file",
                     f"{page}: link '../../shared/DESIGN.md' points outside the repository",
                     f"{page}: link 'also-missing.md': no such file", f"{page}: link 'gone.svg': no such file"]
    assert main([str(tmp_path / "there.md")]) == 0


def test_the_example_flies(double_integrator_fmu, tmp_path):
    examples = sorted((REPO / "examples").glob("*.py"))
    assert examples
    for script in examples:
        done = subprocess.run([sys.executable, str(script), "--fmu", str(double_integrator_fmu), "--out",
                               str(tmp_path)], capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        lines = done.stdout.splitlines()
        assert ": goal, " in lines[0] and "local requests served: assist" in lines[1]
        assert "at v_max = 1.0 m/s: goal" in lines[2]
        assert len(list(tmp_path.glob("example-mission-*/recording.rrd"))) == 1
        assert (tmp_path / "example_trajectory_xy.png").is_file()


def allowed_keys(table_path: str) -> list[str]:
    """The keys the scenario reader accepts in one table, asked of the reader itself: a scenario with an
    unknown key there is refused with the list of the keys it knows."""
    import re

    import planner_controller as pc

    mission = {"environment": {"shape": [4, 4, 2], "obstacle_boxes": [{"lo": [2, 2, 0], "hi": [2, 2, 0]}],
                               "fine_regions": [{"cell": [3, 3, 1], "refinement": 2, "obstacles": [[0, 0, 0]]}]},
               "mission": {"formula": "F a"}, "requests": {"global": {"a": [[1, 1, 0]]},
                                                            "local": [{"name": "b", "cell": [0, 2, 0]}]},
               "planner": {}, "vehicle": {"start": [0, 0, 0]}, "controller": {}, "plant": {"parameters": {}},
               "run": {}}
    if table_path == "route":
        mission = {"environment": {"shape": [2, 1, 1]}, "route": {"cells": [[0, 0, 0], [1, 0, 0]]}}
    table = mission
    for part in table_path.split(".") if table_path else []:
        table = table[part][0] if isinstance(table[part], list) else table[part]
    table["zz_unknown"] = 1
    try:
        pc.load_scenario(mission)
    except pc.ScenarioError as exc:
        assert exc.field_path.endswith("zz_unknown"), exc
        return re.fullmatch(r"one of the keys (.*)", exc.expected).group(1).split(", ")
    raise AssertionError(f"{table_path}: an unknown key was accepted")


TABLES = ("", "environment", "environment.obstacle_boxes", "environment.fine_regions", "route", "mission",
          "planner", "requests", "requests.local", "vehicle", "controller", "plant", "run")


def test_every_scenario_key_is_documented():
    text = (REPO / "docs" / "scenarios.md").read_text()
    missing = []
    for table in TABLES:
        for key in allowed_keys(table):
            # a key of a table by its dotted path; a top-level key by its name, or a section by its heading
            names = [f"`{table}.{key}`"] if table else [f"`{key}`", f"`[{key}]`"]
            if not any(name in text for name in names):
                missing.append(f"{table}.{key}" if table else key)
    assert missing == []


def test_the_documented_examples_load(tmp_path):
    import re

    import planner_controller as pc

    text = (REPO / "docs" / "scenarios.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.DOTALL)
    assert len(blocks) >= 2
    for i, block in enumerate(blocks):
        path = tmp_path / f"example{i}.toml"
        path.write_text(block)
        scenario = pc.load_scenario(path)
        assert (scenario.route is None) == (scenario.mission is not None)

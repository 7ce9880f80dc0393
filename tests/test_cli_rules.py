"""`clearance rules ...` through click's CliRunner."""
from __future__ import annotations

import json
import re
from pathlib import Path

import jsonschema
import pytest
import yaml
from click.testing import CliRunner

from clearance_engine import rules
from clearance_engine.cli import main

RULES_DIR = Path(rules.__file__).resolve().parents[1] / "rules"

BROKEN = """\
standard: mine
title: My table
source: s
condition: c
voltages:
  "220":
    classes:
      tree: {check: vertical, min_distanse_m: 4.5}
      road: {check: vertcal, min_distance_m: -8.0}
"""


def run(*args):
    result = CliRunner().invoke(main, ["rules", *args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    return result


def test_show_gb50545_220():
    res = run("show", "--standard", "gb50545", "--voltage", "220")
    assert res.exit_code == 0
    out = res.stdout
    assert re.search(r"table: gb50545@220kV#sha256:[0-9a-f]{12}", out)
    for header in ("class", "check", "min_m", "margin_m", "condition", "source"):
        assert header in out
    rows = {tuple(line.split()[:4]) for line in out.splitlines()}
    assert ("building", "vertical", "6.00", "0.50") in rows
    assert ("building", "wind_swing", "5.00", "0.50") in rows
    assert ("tree", "vertical", "4.50", "0.50") in rows
    assert ("road", "vertical", "8.00", "0.50") in rows
    assert any(line.startswith("other (residential)") and " 7.50 " in line
               for line in out.splitlines())
    assert "V2" in out and "maximum sag (40 °C, ice)" in out


def test_show_profile_and_json():
    res = run("show", "--standard", "gb50545", "--voltage", "220",
              "--rule-profile", "rs2022-220kv", "--json")
    assert res.exit_code == 0
    data = json.loads(res.stdout)
    assert data["id"].startswith("gb50545/rs2022-220kv@220kV#sha256:")
    assert {(r["object_class"], r["min_distance_m"]) for r in data["rules"]} == {
        ("building", 6.0), ("tree", 3.5), ("road", 8.0), ("river", 7.0)}
    assert data["ground_by_area"]["residential"]["min_distance_m"] == 7.5


def test_show_has_no_profile_option():
    res = CliRunner().invoke(main, ["rules", "show", "--standard", "gb50545", "--voltage",
                                    "220", "--profile", "rs2022-220kv"])
    assert res.exit_code == 2 and "No such option" in res.output


def test_show_nesc_adder_and_altitude():
    res = run("show", "--standard", "nesc-c2-2017", "--voltage", "230", "--json")
    data = json.loads(res.stdout)
    road = next(r for r in data["rules"] if r["object_class"] == "road")
    assert road["min_distance_m"] == pytest.approx(6.835, abs=5e-4)
    res = run("show", "--standard", "nesc-c2-2017", "--voltage", "230", "--altitude-m", "1600")
    assert res.exit_code == 0 and "+alt1600m" in res.stdout
    assert "voltage adder: +1.268" in res.stdout


def test_show_missing_voltage_is_clean_error():
    res = run("show", "--standard", "gb50545", "--voltage", "230")
    assert res.exit_code == 2
    assert "gb50545.yaml" in res.stderr and "no 230 kV class" in res.stderr
    assert "did you mean '220'" in res.stderr


def test_show_custom_file_path(tmp_path):
    path = tmp_path / "t.yaml"
    run("new", "--standard", "gb50545", "--voltage", "110", "--out", str(path))
    res = run("show", "--standard", str(path), "--voltage", "110")
    assert res.exit_code == 0 and "custom-gb50545@110kV" in res.stdout


def test_validate_ok():
    res = run("validate", *map(str, sorted(RULES_DIR.glob("*.yaml"))))
    assert res.exit_code == 0
    assert res.stdout.count("ok: ") == 3


def test_validate_broken_prints_every_error_with_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(BROKEN, encoding="utf-8")
    good = RULES_DIR / "gb50545.yaml"
    res = run("validate", str(good), str(bad))
    assert res.exit_code == 2
    err = res.stderr
    assert f"{bad}:8: voltages.220.classes.tree.min_distanse_m: unknown key" in err
    assert "did you mean 'min_distance_m'" in err
    assert f"{bad}:9: voltages.220.classes.road.check" in err
    assert f"{bad}:9: voltages.220.classes.road.min_distance_m: must be > 0" in err
    assert "1 of 2 file(s) invalid" in err
    assert f"ok: {good}" in res.stdout


def test_validate_malformed_yaml(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("standard: x\ntitle: [unclosed\nsource: s\n", encoding="utf-8")
    res = run("validate", str(bad))
    assert res.exit_code == 2
    assert re.search(rf"{re.escape(str(bad))}:\d+: malformed YAML", res.stderr)


def test_validate_missing_file(tmp_path):
    missing = tmp_path / "nope.yaml"
    res = run("validate", str(missing))
    assert res.exit_code == 2
    assert f"error: {missing}: cannot read rule file" in res.stderr


def test_show_broken_file_prints_file_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(BROKEN, encoding="utf-8")
    res = run("show", "--standard", str(bad), "--voltage", "220")
    assert res.exit_code == 2
    assert res.stderr.startswith(f"error: {bad}:8: voltages.220.classes.tree.min_distanse_m")
    assert res.stdout == ""


def test_schema_is_valid_json_schema():
    res = run("schema")
    assert res.exit_code == 0
    schema = json.loads(res.stdout)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema == rules.json_schema()


@pytest.mark.parametrize("standard,voltage,extra", [
    ("gb50545", "220", []), ("nesc-c2-2017", "345", []),
    ("gb50545", "220", ["--rule-profile", "rs2022-220kv"])])
def test_new_writes_a_valid_starter(tmp_path, standard, voltage, extra):
    out = tmp_path / "mine.yaml"
    res = run("new", "--standard", standard, "--voltage", voltage, "--out", str(out),
              "--id", "mine", *extra)
    assert res.exit_code == 0 and out.is_file()
    assert run("validate", str(out)).exit_code == 0
    doc = yaml.safe_load(out.read_text("utf-8"))
    assert doc["standard"] == "mine" and list(doc["voltages"]) == [voltage]
    src = rules.load_ruleset(standard, float(voltage),
                             profile=extra[1] if extra else None)
    copy = rules.load_ruleset(str(out), float(voltage))
    assert len(copy.rules) == len(src.rules)
    assert copy.max_vertical_m() == pytest.approx(src.max_vertical_m(), abs=1e-4)


def test_new_refuses_to_overwrite(tmp_path):
    out = tmp_path / "mine.yaml"
    out.write_text("keep me", encoding="utf-8")
    res = run("new", "--standard", "gb50545", "--voltage", "220", "--out", str(out))
    assert res.exit_code == 2 and "exists" in res.stderr
    assert out.read_text(encoding="utf-8") == "keep me"
    res = run("new", "--standard", "gb50545", "--voltage", "220", "--out", str(out), "--force")
    assert res.exit_code == 0 and "standard:" in out.read_text(encoding="utf-8")


def test_list():
    res = run("list")
    assert res.exit_code == 0
    assert "gb50545: 110, 220, 330, 500, 750 kV" in res.stdout
    assert "rs2022-220kv (profile over gb50545)" in res.stdout
    data = json.loads(run("list", "--json").stdout)
    assert {d["id"] for d in data} == {"gb50545", "nesc-c2-2017", "rs2022-220kv"}

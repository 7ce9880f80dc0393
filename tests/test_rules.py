"""Rule tables: shipped values, strict loading, schema, profiles, adder, fuzzing."""
from __future__ import annotations

import copy
import hashlib
import json
import math
import textwrap
from pathlib import Path

import jsonschema
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clearance_engine import rules
from clearance_engine.errors import RuleFileError
from clearance_engine.rules import load_ruleset

RULES_DIR = Path(rules.__file__).resolve().parents[1] / "rules"
SHIPPED = sorted(RULES_DIR.glob("*.yaml"))

# (voltage kV, class, check, metres, tag) from docs/clearance-standards.md.
GB50545 = [
    (110, "building", "vertical", 5.0, "V"), (220, "building", "vertical", 6.0, "V2"),
    (330, "building", "vertical", 7.0, "V"), (500, "building", "vertical", 9.0, "V2"),
    (750, "building", "vertical", 11.5, "V"),
    (110, "building", "wind_swing", 4.0, "V2"), (220, "building", "wind_swing", 5.0, "V2"),
    (330, "building", "wind_swing", 6.0, "V2"), (500, "building", "wind_swing", 8.5, "V2"),
    (110, "tree", "vertical", 4.0, "V"), (220, "tree", "vertical", 4.5, "V2"),
    (330, "tree", "vertical", 5.5, "V"), (500, "tree", "vertical", 7.0, "V2"),
    (110, "tree", "wind_swing", 3.5, "V"), (220, "tree", "wind_swing", 4.0, "V2"),
    (330, "tree", "wind_swing", 5.0, "V"), (500, "tree", "wind_swing", 7.0, "V2"),
    (220, "street_tree", "vertical", 3.5, "C"), (500, "street_tree", "vertical", 7.0, "C"),
    (110, "road", "vertical", 7.0, "V"), (220, "road", "vertical", 8.0, "V2"),
    (330, "road", "vertical", 9.0, "V"), (500, "road", "vertical", 14.0, "V2"),
    (750, "road", "vertical", 19.5, "V"),
    (220, "river", "vertical", 7.0, "C"), (500, "river", "vertical", 9.5, "C"),
    (220, "river_non_navigable", "vertical", 4.0, "C"),
    (500, "river_non_navigable", "vertical", 6.5, "C"),
]
GB50545_GROUND = {  # residential, non_residential, hard_to_reach
    110: ((7.0, 6.0, 5.0), "V2"), 220: ((7.5, 6.5, 5.5), "V2"),
    330: ((8.5, 7.5, 6.5), "V2"), 500: ((14.0, 11.0, 8.5), "V"),
}
# (voltage, class, check) the sources give no number for.
GB50545_ABSENT = [(110, "river", "vertical"), (330, "river", "vertical"),
                  (750, "tree", "vertical"), (750, "river", "vertical"),
                  (750, "building", "wind_swing"), (750, "other", "vertical"),
                  (110, "street_tree", "vertical"), (220, "road", "horizontal")]


def write(tmp_path: Path, text: str, name: str = "custom.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


MINIMAL = """\
standard: mine
title: My table
source: my survey contract
condition: maximum sag
voltages:
  "220":
    ground:
      residential: {min_distance_m: 7.5}
    classes:
      tree:
        check: vertical
        min_distance_m: 4.5
      building:
        - {check: vertical, min_distance_m: 6.0}
        - {check: wind_swing, min_distance_m: 5.0}
"""


# --------------------------------------------------------------- shipped values

@pytest.mark.parametrize("voltage,cls,check,metres,tag", GB50545)
def test_gb50545_values_and_tags(voltage, cls, check, metres, tag):
    rule = load_ruleset("gb50545", voltage).rule_for(cls, check)
    assert rule is not None
    assert rule.min_distance_m == metres
    assert rule.source == tag


@pytest.mark.parametrize("voltage", sorted(GB50545_GROUND))
def test_gb50545_ground_by_area(voltage):
    (res, nonres, hard), tag = GB50545_GROUND[voltage]
    rs = load_ruleset("gb50545", voltage)
    got = {a: (r.min_distance_m, r.source, r.object_class, r.check)
           for a, r in rs.ground_by_area.items()}
    assert got == {"residential": (res, tag, "other", "vertical"),
                   "non_residential": (nonres, tag, "other", "vertical"),
                   "hard_to_reach": (hard, tag, "other", "vertical")}
    assert rs.rule_for("other", area="residential").min_distance_m == res
    assert rs.rule_for("other").min_distance_m == nonres  # default area


@pytest.mark.parametrize("voltage,cls,check", GB50545_ABSENT)
def test_gb50545_absent_classes_stay_absent(voltage, cls, check):
    assert load_ruleset("gb50545", voltage).rule_for(cls, check) is None


def test_gb50545_has_no_unexpected_rules():
    expected = {(v, c, k) for v, c, k, _, _ in GB50545}
    got = {(v, r.object_class, r.check) for v in (110, 220, 330, 500, 750)
           for r in load_ruleset("gb50545", v).rules}
    assert got == expected


def test_gb50545_design_conditions_and_margins():
    rs = load_ruleset("gb50545", 220)
    vert, swing = rs.rule_for("building"), rs.rule_for("building", "wind_swing")
    assert (vert.design.conductor_temp_c, vert.design.ice, vert.design.wind) == (40.0, True, False)
    assert (swing.design.conductor_temp_c, swing.design.wind) == (None, True)
    assert vert.warning_margin_m == 0.5
    assert load_ruleset("gb50545", 500).rule_for("road").warning_margin_m == 1.0
    assert "40 °C" in rs.condition and "wind swing" in rs.condition


def test_c_values_are_commented_in_the_files():
    """Every C-tagged rule has a comment saying so right above or in its note."""
    for path in SHIPPED:
        parsed = rules.parse_file(path)
        lines = path.read_text(encoding="utf-8").splitlines()
        doc = parsed.data
        entries = doc.get("voltages") or {"": doc.get("base")}
        for vname, entry in entries.items():
            for cname, spec, kp in rules._rule_specs(entry.get("classes"),
                                                     f"voltages.{vname}.classes"):
                if spec["source"] != "C":
                    continue
                line = parsed.lines[kp if "[" not in kp else kp.split("[")[0]]
                above = lines[max(0, line - 8):line]
                assert any(t.strip().startswith("#") and "C value" in t for t in above), (path, kp)
                assert "(C value)" in (spec["note"] or ""), (path, kp)


def test_every_shipped_file_names_source_and_condition():
    for path in SHIPPED:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        assert doc["source"].strip() and doc["condition"].strip()
        assert path.stem == (doc.get("standard") or doc.get("profile"))


def test_ruleset_id_and_hash():
    path = RULES_DIR / "gb50545.yaml"
    rs = load_ruleset("gb50545", 220)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    assert rs.file_sha256 == sha
    assert rs.id == f"gb50545@220kV#sha256:{sha[:12]}"
    assert Path(rs.file_path).resolve() == path.resolve()


def test_max_vertical_m():
    rs = load_ruleset("gb50545", 220)
    assert rs.max_vertical_m() == 8.5              # road 8.0 + 0.5
    assert load_ruleset("gb50545", 500).max_vertical_m("residential") == 15.0  # ground 14 + 1


def test_tables_are_frozen():
    rs = load_ruleset("gb50545", 220)
    with pytest.raises(AttributeError):
        rs.rules[0].min_distance_m = 1.0  # type: ignore[misc]


# ----------------------------------------------------------------- profiles

def test_rs2022_profile_reproduces_published_table():
    rs = load_ruleset("gb50545", 220, profile="rs2022-220kv")
    got = {(r.object_class, r.check): r.min_distance_m for r in rs.rules}
    assert got == {("building", "vertical"): 6.0, ("tree", "vertical"): 3.5,
                   ("road", "vertical"): 8.0, ("river", "vertical"): 7.0}
    base = load_ruleset("gb50545", 220)
    assert rs.ground_by_area == base.ground_by_area
    assert rs.profile == "rs2022-220kv" and rs.standard == "gb50545"
    assert rs.id.startswith("gb50545/rs2022-220kv@220kV#sha256:")
    assert rs.rule_for("tree").source == "C"
    assert base.rule_for("tree").min_distance_m == 4.5      # general rule untouched


def test_profile_hash_covers_base_and_profile(tmp_path):
    base_raw = (RULES_DIR / "gb50545.yaml").read_bytes()
    prof_raw = (RULES_DIR / "rs2022-220kv.yaml").read_bytes()
    rs = load_ruleset("gb50545", 220, profile="rs2022-220kv")
    assert rs.file_sha256 == rules._combined_sha256(base_raw, prof_raw)
    assert rs.file_sha256 != load_ruleset("gb50545", 220).file_sha256
    # a copy of the profile with one byte changed gives another hash
    prof = tmp_path / "p.yaml"
    prof.write_bytes(prof_raw + b"\n# changed\n")
    assert load_ruleset("gb50545", 220, profile=str(prof)).file_sha256 != rs.file_sha256


def test_profile_given_as_standard_is_the_same_table():
    a = load_ruleset("rs2022-220kv", 220)
    b = load_ruleset("gb50545", 220, profile="rs2022-220kv")
    assert a.id == b.id and a.rules == b.rules


def test_profile_lacks_voltage():
    with pytest.raises(RuleFileError) as exc:
        load_ruleset("gb50545", 110, profile="rs2022-220kv")
    assert "rs2022-220kv.yaml" in str(exc.value) and exc.value.suggestion == "220"


def test_profile_for_another_standard(tmp_path):
    with pytest.raises(RuleFileError, match="not 'nesc-c2-2017'"):
        load_ruleset("nesc-c2-2017", 220, profile="rs2022-220kv")


def test_custom_profile_with_relative_base(tmp_path):
    write(tmp_path, MINIMAL, "mine.yaml")
    prof = write(tmp_path, """\
        profile: strict
        base: mine.yaml
        title: stricter trees
        source: our policy
        condition: maximum sag
        warning_margin_m: 1.0
        voltages:
          220:
            drop_classes: [building]
            classes:
              tree: {check: vertical, min_distance_m: 5.0}
        """, "strict.yaml")
    rs = load_ruleset(str(prof), 220)
    assert rs.profile == "strict" and rs.standard == "mine"
    assert rs.rule_for("tree").min_distance_m == 5.0
    assert rs.rule_for("tree").warning_margin_m == 1.0
    assert rs.rule_for("building") is None
    assert rs.rule_for("other", area="residential").min_distance_m == 7.5


def test_profile_drop_unknown_class(tmp_path):
    prof = write(tmp_path, """\
        profile: p
        base: gb50545
        title: t
        source: s
        condition: c
        voltages:
          220:
            drop_classes: [stret_tree]
        """)
    with pytest.raises(RuleFileError) as exc:
        load_ruleset("gb50545", 220, profile=str(prof))
    assert exc.value.suggestion == "street_tree"
    assert exc.value.key_path == "voltages.220.drop_classes[0]" and exc.value.line == 8


# ------------------------------------------------------------ voltage adder

def test_nesc_worked_example_230kv_over_roads():
    rs = load_ruleset("nesc-c2-2017", 230)
    road = rs.rule_for("road").min_distance_m
    assert road == pytest.approx(6.835, abs=5e-4)
    assert road == pytest.approx(18.5 * 0.3048 + (242 / math.sqrt(3) - 22) * 0.01016, abs=1e-12)
    assert rs.adder_m == pytest.approx(1.196, abs=5e-4)
    assert rs.rule_for("building", "horizontal").min_distance_m == pytest.approx(2.286 + rs.adder_m)
    assert rs.rule_for("tree") is None
    assert rs.rule_for("other", area="hard_to_reach").min_distance_m == pytest.approx(
        4.4196 + rs.adder_m)


def test_nesc_max_voltage_fallback_and_low_voltage():
    # 220 kV is not in the C84.1 table: maximum = 220 x 1.05
    rs = load_ruleset("nesc-c2-2017", 220)
    assert rs.adder_m == pytest.approx((231 / math.sqrt(3) - 22) * 0.01016)
    # 34.5 kV: 36.5 / sqrt(3) = 21.1 kV to ground, below 22 kV: no adder
    rs = load_ruleset("nesc-c2-2017", 34.5)
    assert rs.adder_m == 0.0 and rs.rule_for("road").min_distance_m == pytest.approx(5.6388)


@pytest.mark.parametrize("altitude,steps", [(None, 0), (800, 0), (1000, 0), (1001, 1),
                                            (1300, 1), (1301, 2), (2500, 5)])
def test_nesc_altitude_adder(altitude, steps):
    base = (242 / math.sqrt(3) - 22) * 0.01016
    rs = load_ruleset("nesc-c2-2017", 230, altitude_m=altitude)
    assert rs.adder_m == pytest.approx(base * (1 + 0.03 * steps))
    if altitude is not None:
        assert f"+alt{altitude:g}m" in rs.id


def test_altitude_ignored_for_fixed_tables():
    rs = load_ruleset("gb50545", 220, altitude_m=3000)
    assert rs.altitude_m is None and rs.rule_for("road").min_distance_m == 8.0


@pytest.mark.parametrize("voltage", [0.4, 1000])
def test_nesc_voltage_outside_range(voltage):
    with pytest.raises(RuleFileError, match="outside") as exc:
        load_ruleset("nesc-c2-2017", voltage)
    assert exc.value.path.endswith("nesc-c2-2017.yaml") and exc.value.line is not None


# ---------------------------------------------------------- strict loading

def _load_err(tmp_path, text, voltage=220, **kw) -> RuleFileError:
    path = write(tmp_path, text)
    with pytest.raises(RuleFileError) as exc:
        load_ruleset(str(path), voltage, **kw)
    assert str(path) in str(exc.value)
    assert exc.value.path == str(path)
    return exc.value


def test_minimal_custom_file_loads(tmp_path):
    rs = load_ruleset(str(write(tmp_path, MINIMAL)), 220)
    assert rs.standard == "mine" and rs.rule_for("tree").min_distance_m == 4.5
    assert rs.rule_for("building", "wind_swing").min_distance_m == 5.0
    assert rs.rule_for("tree").warning_margin_m == 0.0        # no margin stated anywhere
    assert rs.rule_for("other", area="non_residential") is None
    # standard argument and path= agree
    assert load_ruleset("mine", 220, path=tmp_path / "custom.yaml").id == rs.id


def test_unknown_key_names_line_path_and_suggestion(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("min_distance_m: 4.5", "min_distanse_m: 4.5"))
    assert err.line == 12
    assert err.key_path == "voltages.220.classes.tree.min_distanse_m"
    assert err.suggestion == "min_distance_m"
    assert "custom.yaml:12: voltages.220.classes.tree.min_distanse_m" in str(err)
    assert "did you mean 'min_distance_m'" in str(err)


def test_wrong_type(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("min_distance_m: 4.5", "min_distance_m: '4.5'"))
    assert (err.line, err.key_path) == (12, "voltages.220.classes.tree.min_distance_m")
    assert "expected a number" in str(err)


def test_bool_is_not_a_number(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("min_distance_m: 4.5", "min_distance_m: yes"))
    assert err.key_path == "voltages.220.classes.tree.min_distance_m"


@pytest.mark.parametrize("value", ["-4.5", "0", ".nan", ".inf"])
def test_bad_distance(tmp_path, value):
    err = _load_err(tmp_path, MINIMAL.replace("min_distance_m: 4.5", f"min_distance_m: {value}"))
    assert (err.line, err.key_path) == (12, "voltages.220.classes.tree.min_distance_m")


def test_negative_margin(tmp_path):
    text = MINIMAL.replace('  "220":\n', '  "220":\n    warning_margin_m: -0.5\n')
    err = _load_err(tmp_path, text)
    assert (err.line, err.key_path) == (7, "voltages.220.warning_margin_m")


def test_duplicate_class_key(tmp_path):
    text = MINIMAL + "      tree:\n        check: vertical\n        min_distance_m: 3.0\n"
    err = _load_err(tmp_path, text)
    assert err.line == 16 and err.key_path == "voltages.220.classes.tree"
    assert "duplicate" in str(err) and "line 10" in str(err)


def test_duplicate_check_in_class(tmp_path):
    text = MINIMAL.replace("check: wind_swing", "check: vertical")
    err = _load_err(tmp_path, text)
    assert err.key_path == "voltages.220.classes.building[1].check" and err.line == 15
    assert "duplicate" in str(err)


def test_unknown_check(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("check: vertical\n", "check: vertcal\n"))
    assert (err.line, err.key_path, err.suggestion) == (
        11, "voltages.220.classes.tree.check", "vertical")


def test_unknown_area(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("residential:", "residental:"))
    assert (err.key_path, err.suggestion, err.line) == (
        "voltages.220.ground.residental", "residential", 8)


def test_other_belongs_in_ground(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("      tree:\n", "      other:\n"))
    assert err.suggestion == "ground" and err.key_path == "voltages.220.classes.other"


def test_missing_voltage_class(tmp_path):
    err = _load_err(tmp_path, MINIMAL, voltage=110)
    assert err.key_path == "voltages" and err.suggestion == "220" and err.line == 5


def test_missing_required_key(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("source: my survey contract\n", ""))
    assert err.key_path == "source" and "missing" in str(err) and err.line == 1


def test_unknown_top_level_key(tmp_path):
    err = _load_err(tmp_path, "titel: x\n" + MINIMAL)
    assert (err.line, err.key_path, err.suggestion) == (1, "titel", "title")


def test_both_forms_rejected(tmp_path):
    text = MINIMAL + "base:\n  classes:\n    road: {check: vertical, min_distance_m: 5.0}\n"
    err = _load_err(tmp_path, text)
    assert "exactly one of" in str(err)


def test_voltage_adder_key_in_fixed_table(tmp_path):
    text = MINIMAL.replace("min_distance_m: 4.5",
                           "min_distance_m: 4.5\n        voltage_adder: true")
    err = _load_err(tmp_path, text)
    assert err.key_path == "voltages.220.classes.tree.voltage_adder" and err.line == 13


def test_bad_voltage_key(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace('"220":', "high:"))
    assert err.key_path == "voltages.high" and err.line == 6


def test_malformed_yaml_has_line(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("classes:\n", "classes: [\n"))
    assert "malformed YAML" in str(err) and err.line == 11      # where the parser choked
    err = _load_err(tmp_path, MINIMAL.replace("min_distance_m: 5.0}", "min_distance_m: 5.0"))
    assert "malformed YAML" in str(err) and err.line == 16


def test_tabs_and_bad_bytes(tmp_path):
    path = tmp_path / "bin.yaml"
    path.write_bytes(MINIMAL.encode() + b"\xff\xfe\n")
    with pytest.raises(RuleFileError, match="UTF-8") as exc:
        load_ruleset(str(path), 220)
    assert exc.value.line == 16
    path.write_bytes(MINIMAL.encode() + b"title2: \x07\n")
    with pytest.raises(RuleFileError, match="malformed") as exc:
        load_ruleset(str(path), 220)
    assert exc.value.line == 16


@pytest.mark.parametrize("text", ["", "- a\n- b\n", "just text\n", "~\n"])
def test_not_a_mapping(tmp_path, text):
    err = _load_err(tmp_path, text)
    assert "mapping" in str(err)


@pytest.mark.parametrize("opener", ["[", "{a: ", "- "])
def test_deep_nesting(tmp_path, opener):
    err = _load_err(tmp_path, opener * 3000)
    assert "too deep" in str(err) or "malformed" in str(err)


def test_empty_voltage_class(tmp_path):
    err = _load_err(tmp_path, MINIMAL.split("    ground:")[0] + "    note: nothing here\n")
    assert err.key_path == "voltages.220" and "no rules" in str(err)


def test_recursive_alias(tmp_path):
    err = _load_err(tmp_path, MINIMAL.replace("condition: maximum sag",
                                              "condition: &a [*a]"))
    assert err.key_path == "condition"


def test_anchors_and_merge_keys_work(tmp_path):
    text = MINIMAL.replace(
        "      tree:\n        check: vertical\n        min_distance_m: 4.5\n",
        "      tree: &t\n        check: vertical\n        min_distance_m: 4.5\n"
        "      bush:\n        <<: *t\n        min_distance_m: 2.0\n")
    rs = load_ruleset(str(write(tmp_path, text)), 220)
    assert rs.rule_for("bush").min_distance_m == 2.0 and rs.rule_for("tree").min_distance_m == 4.5


def test_integer_voltage_keys_and_float_request(tmp_path):
    rs = load_ruleset(str(write(tmp_path, MINIMAL.replace('"220":', "220:"))), 220.0)
    assert rs.voltage_kv == 220.0


def test_duplicate_voltage_numerically(tmp_path):
    text = MINIMAL + '  "220.0":\n    classes:\n      road: {check: vertical, min_distance_m: 8}\n'
    err = _load_err(tmp_path, text)
    assert "given twice" in str(err) and err.line == 16


def test_unknown_standard_suggests():
    with pytest.raises(RuleFileError) as exc:
        load_ruleset("gb5054", 220)
    assert exc.value.suggestion == "gb50545"


def test_missing_file(tmp_path):
    with pytest.raises(RuleFileError, match="no such rule file"):
        load_ruleset(str(tmp_path / "nope.yaml"), 220)


@pytest.mark.parametrize("voltage", [0, -220, float("nan"), "abc"])
def test_bad_requested_voltage(voltage):
    with pytest.raises(RuleFileError):
        load_ruleset("gb50545", voltage)


def test_path_and_other_standard(tmp_path):
    with pytest.raises(RuleFileError, match="not 'gb50545'"):
        load_ruleset("gb50545", 220, path=write(tmp_path, MINIMAL))


def test_validate_file_collects_every_error(tmp_path):
    text = (MINIMAL.replace("min_distance_m: 4.5", "min_distance_m: -4.5")
            .replace("check: wind_swing", "check: windswing").replace("title:", "titl:"))
    errors = rules.validate_file(write(tmp_path, text))
    got = {(e.key_path, e.line) for e in errors}
    assert ("voltages.220.classes.tree.min_distance_m", 12) in got
    assert ("voltages.220.classes.building[1].check", 15) in got
    assert ("titl", 2) in got
    assert ("title", 1) in got                                 # now missing
    assert rules.validate_file(write(tmp_path, MINIMAL)) == []


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_files_validate(path):
    assert rules.validate_file(path) == []


# ------------------------------------------------------------------- schema

def _json_form(path_or_text) -> object:
    text = path_or_text.read_text("utf-8") if isinstance(path_or_text, Path) else path_or_text
    return json.loads(json.dumps(yaml.safe_load(text)))    # YAML int keys -> JSON strings


@pytest.fixture(scope="module")
def validator():
    schema = rules.json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_files_match_schema(validator, path):
    errors = list(validator.iter_errors(_json_form(path)))
    assert errors == []


MANGLES = {
    "unknown key": ("min_distance_m: 4.5", "min_distanse_m: 4.5"),
    "negative distance": ("min_distance_m: 4.5", "min_distance_m: -4.5"),
    "wrong type": ("min_distance_m: 4.5", "min_distance_m: '4.5'"),
    "unknown check": ("check: wind_swing", "check: sideways"),
    "missing title": ("title: My table\n", ""),
    "other in classes": ("      tree:\n", "      other:\n"),
    "bad area": ("residential:", "residental:"),
    "bad voltage key": ('"220":', "high:"),
    "negative margin": ("min_distance_m: 7.5}", "min_distance_m: 7.5, warning_margin_m: -1}"),
}


@pytest.mark.parametrize("case", sorted(MANGLES))
def test_schema_rejects_what_loader_rejects(validator, tmp_path, case):
    old, new = MANGLES[case]
    assert old in MINIMAL
    text = MINIMAL.replace(old, new)
    assert not validator.is_valid(_json_form(text))
    assert rules.validate_file(write(tmp_path, text)) != []
    assert validator.is_valid(_json_form(MINIMAL))


def test_schema_has_description_for_every_key():
    def walk(node):
        if isinstance(node, dict):
            for name, sub in node.get("properties", {}).items():
                assert sub.get("description"), name
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(rules.json_schema())


def test_docs_mention_every_key(repo_root):
    doc = (repo_root / "docs" / "RULES.md").read_text(encoding="utf-8")
    missing = sorted(k for k in rules.declared_keys() if f"`{k}`" not in doc)
    assert missing == []
    assert rules.key_reference() in doc        # the reference section is current


# ------------------------------------------------------------ starter files

@pytest.mark.parametrize("standard,voltage,profile", [
    ("gb50545", 110, None), ("gb50545", 220, None), ("gb50545", 750, None),
    ("gb50545", 220, "rs2022-220kv"), ("nesc-c2-2017", 230, None)])
def test_starter_file_validates_and_reproduces_table(tmp_path, standard, voltage, profile):
    rs = load_ruleset(standard, voltage, profile=profile)
    path = write(tmp_path, rules.starter_yaml(rs, "my-table"))
    assert rules.validate_file(path) == []
    copy_rs = load_ruleset(str(path), voltage)
    assert copy_rs.standard == "my-table"

    def key(r):
        return (r.object_class, r.check, round(r.min_distance_m, 4), r.warning_margin_m,
                r.design, r.source, r.note)
    assert sorted(map(key, copy_rs.rules)) == sorted(map(key, rs.rules))
    assert {a: key(r) for a, r in copy_rs.ground_by_area.items()} == {
        a: key(r) for a, r in rs.ground_by_area.items()}


def test_starter_rejects_bad_id():
    with pytest.raises(RuleFileError):
        rules.starter_yaml(load_ruleset("gb50545", 220), "Bad Id")


def test_format_table_lists_every_rule_and_gap():
    text = rules.format_table(load_ruleset("gb50545", 750))
    assert "gb50545@750kV#sha256:" in text
    assert "11.50" in text and "19.50" in text
    assert "no rule (judged unverified): tree, river, other" in text


# ------------------------------------------------------------------ fuzzing

_SEED_DOCS = {p.name: yaml.safe_load(p.read_text("utf-8")) for p in SHIPPED}
_SEED_DOCS["minimal"] = yaml.safe_load(MINIMAL)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


_junk = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                  st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                  st.lists(st.integers(), max_size=3),
                  st.dictionaries(st.text(max_size=6), st.integers(), max_size=3))


@st.composite
def mangled_docs(draw):
    name = draw(st.sampled_from(sorted(_SEED_DOCS)))
    doc = copy.deepcopy(_SEED_DOCS[name])
    for _ in range(draw(st.integers(1, 4))):
        paths = list(_paths(doc))
        where = draw(st.sampled_from(paths))
        if not where:
            continue
        parent = doc
        for step in where[:-1]:
            parent = parent[step]
        last = where[-1]
        op = draw(st.sampled_from(["rename", "retype", "negate", "delete"]))
        if op == "rename" and isinstance(parent, dict):
            new = draw(st.one_of(st.text(max_size=15), st.integers(-5, 1000)))
            parent[new] = parent.pop(last)
        elif op == "retype":
            parent[last] = draw(_junk)
        elif op == "negate" and isinstance(parent[last], (int, float)) \
                and not isinstance(parent[last], bool):
            parent[last] = -parent[last]
        elif op == "delete":
            del parent[last]
    return name, doc


def _voltage_of(name: str, doc) -> float:
    if name == "nesc-c2-2017.yaml":
        return 230.0
    return 220.0


FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def _assert_loads_or_rule_error(path: Path, voltage: float):
    try:
        rs = load_ruleset(str(path), voltage)
    except RuleFileError as exc:
        assert str(path) in str(exc)
        return
    assert isinstance(rs, rules.RuleSet)
    for r in (*rs.rules, *rs.ground_by_area.values()):
        assert r.check in rules.CHECKS
        assert r.min_distance_m > 0 and math.isfinite(r.min_distance_m)
        assert r.warning_margin_m >= 0


@FUZZ
@given(mangled_docs())
def test_fuzz_mangled_documents(tmp_path, case):
    name, doc = case
    path = tmp_path / "mangled.yaml"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    _assert_loads_or_rule_error(path, _voltage_of(name, doc))


_TEXTS = {p.name: p.read_text("utf-8") for p in SHIPPED} | {"minimal": MINIMAL}


@FUZZ
@given(st.sampled_from(sorted(_TEXTS)), st.data())
def test_fuzz_mangled_text(tmp_path, name, data):
    text = _TEXTS[name]
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(text)))
        j = data.draw(st.integers(i, min(len(text), i + 20)))
        text = text[:i] + data.draw(st.text(max_size=8)) + text[j:]
    path = tmp_path / "mangled.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    _assert_loads_or_rule_error(path, _voltage_of(name, None))


@FUZZ
@given(st.binary(max_size=200))
def test_fuzz_garbage_bytes(tmp_path, raw):
    path = tmp_path / "garbage.yaml"
    path.write_bytes(raw)
    _assert_loads_or_rule_error(path, 220.0)


def test_docs_minimal_example_validates(repo_root, tmp_path):
    doc = (repo_root / "docs" / "RULES.md").read_text(encoding="utf-8")
    block = doc.split("A minimal table:")[1].split("```yaml\n")[1].split("```")[0]
    path = write(tmp_path, block)
    assert rules.validate_file(path) == []
    rs = load_ruleset(str(path), 220)
    assert rs.rule_for("railway").warning_margin_m == 1.0
    assert rs.rule_for("tree").warning_margin_m == 0.5
    assert rs.rule_for("building", "wind_swing").design.wind is True

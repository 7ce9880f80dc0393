"""Clearance rule tables: strict YAML -> frozen, resolved tables.

CONTRACT (used by judge, store, CLI; keep these names and signatures):

    ClassRule      one object class's requirement at one voltage
    RuleSet        the resolved table for one standard (+profile) and voltage
    load_ruleset(standard: str, voltage_kv: float, profile: str | None = None,
                 path: str | Path | None = None, altitude_m: float | None = None) -> RuleSet

Also: validate_file(path) -> list[RuleFileError], json_schema() -> dict,
format_table / ruleset_to_dict / starter_yaml (what the CLI prints or writes).

Every key of the file format is declared once, below (``STANDARD_FILE``,
``PROFILE_FILE``): type, default, description. The loader validates against
those declarations and ``json_schema()`` is generated from them, so the two
cannot drift. The format is documented for users in docs/RULES.md.
"""
from __future__ import annotations

import hashlib
import importlib.resources
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from . import limits
from .errors import RuleFileError, closest
from .records import AREAS, DEFAULT_AREA

CHECKS = ("vertical", "horizontal", "wind_swing")
FORMAT_VERSION = 1
RULESETS_PACKAGE = "clearance_engine.rulesets"


@dataclass(frozen=True)
class DesignCondition:
    """Conductor state the rule must hold under (e.g. maximum sag at 40 °C)."""

    conductor_temp_c: float | None = None
    ice: bool = False
    wind: bool = False
    note: str | None = None
    ice_mm: float | None = None        # radial design ice (None: analysis.design default)
    ice_temp_c: float | None = None    # conductor temperature of the iced state
    wind_ms: float | None = None       # design wind speed of a wind-swing check (m/s, 10 m height)

    def describe(self) -> str:
        parts = []
        if self.conductor_temp_c is not None:
            parts.append(f"{self.conductor_temp_c:g} °C")
        if self.ice:
            parts.append("ice")
        if self.wind:
            parts.append("wind" if self.wind_ms is None else f"wind {self.wind_ms:g} m/s")
        text = ", ".join(parts)
        if self.note:
            return f"{self.note} ({text})" if text else self.note
        return text or "-"


@dataclass(frozen=True)
class ClassRule:
    object_class: str
    check: str                      # one of CHECKS
    min_distance_m: float
    warning_margin_m: float = 0.0
    design: DesignCondition = field(default_factory=DesignCondition)
    source: str | None = None       # note / source tag (V2, V, C ...)
    note: str | None = None         # free text, e.g. why a C value is shipped


@dataclass(frozen=True)
class RuleSet:
    """One table: a standard (optionally a named profile) at one voltage."""

    standard: str
    title: str
    source: str
    voltage_kv: float
    profile: str | None
    file_path: str
    file_sha256: str
    rules: tuple[ClassRule, ...]
    # Conductor-to-ground ("other") per area type: residential, ...
    ground_by_area: dict[str, ClassRule]
    condition: str = ""
    # Voltage-adder tables only: the adder added to every base distance (m)
    # and the altitude it was computed for (None: no altitude adder).
    adder_m: float | None = None
    altitude_m: float | None = None
    # Issue 23 analysis (docs/ANALYSIS.md): analysis.grading.GradingTable
    # (None: the stated default), growth rates (m/year) per class and their
    # default and source, and the fall-in statement.
    grading: Any = None
    growth_m_per_year: dict = field(default_factory=dict)
    growth_default_m_per_year: float | None = None
    growth_source: str | None = None
    fall_in: dict | None = None

    def growth_rate(self, object_class: str) -> tuple[float, str]:
        """(m/year, source) of a class: the file's rate, its default, else the
        documented default of analysis.grading."""
        from .analysis.grading import DEFAULT_GROWTH_M_PER_YEAR

        if object_class in self.growth_m_per_year:
            return self.growth_m_per_year[object_class], self.growth_source or self.id
        if self.growth_default_m_per_year is not None:
            return self.growth_default_m_per_year, self.growth_source or self.id
        return DEFAULT_GROWTH_M_PER_YEAR, "default 0.3 m/year (peer software, docs/ANALYSIS.md)"

    @property
    def id(self) -> str:
        """Names the table in every report: standard, profile, voltage, hash."""
        prof = f"/{self.profile}" if self.profile else ""
        alt = f"+alt{self.altitude_m:g}m" if self.altitude_m is not None else ""
        return f"{self.standard}{prof}@{self.voltage_kv:g}kV{alt}#sha256:{self.file_sha256[:12]}"

    def rule_for(self, object_class: str, check: str = "vertical",
                 area: str = DEFAULT_AREA) -> ClassRule | None:
        """The rule for a class, or None where the table leaves a gap."""
        if object_class == "other" and check == "vertical":
            return self.ground_by_area.get(area)
        for rule in self.rules:
            if rule.object_class == object_class and rule.check == check:
                return rule
        return None

    def max_vertical_m(self, area: str = DEFAULT_AREA) -> float | None:
        """Largest vertical threshold plus margin over every class (None if empty).

        What an observed column must reach to be called safe when no surface
        was seen below the conductor.
        """
        cands = [r.min_distance_m + r.warning_margin_m for r in self.rules if r.check == "vertical"]
        ground = self.ground_by_area.get(area)
        if ground is not None:
            cands.append(ground.min_distance_m + ground.warning_margin_m)
        return max(cands) if cands else None

    def classes(self) -> tuple[str, ...]:
        """Object classes with at least one rule ("other" when ground is set)."""
        names = dict.fromkeys(r.object_class for r in self.rules)
        if self.ground_by_area:
            names["other"] = None
        return tuple(names)


# ---------------------------------------------------------------------------
# Declarations: every key of the format, in one place
# ---------------------------------------------------------------------------

REQUIRED = object()          # Key.default for a key that must be present
ID_PATTERN = r"^[a-z0-9][a-z0-9._-]*$"
CLASS_PATTERN = r"^[a-z][a-z0-9_]*$"
VOLTAGE_PATTERN = r"^[0-9]+(\.[0-9]+)?$"


@dataclass(frozen=True)
class Scalar:
    """A YAML scalar: ``string``, ``number`` (finite, not bool) or ``boolean``."""

    kind: str
    nullable: bool = False
    minimum: float | None = None
    exclusive_minimum: float | None = None
    enum: tuple | None = None
    pattern: str | None = None


@dataclass(frozen=True)
class Key:
    type: Any
    description: str
    default: Any = REQUIRED


@dataclass(frozen=True)
class Record:
    """A mapping with fixed keys; unknown keys are errors."""

    keys: dict
    description: str = ""
    # Groups of keys of which exactly one group must be present (in full).
    one_of_required: tuple = ()


@dataclass(frozen=True)
class MapOf:
    """A mapping with user-chosen keys (``voltage`` numbers or class ``name``s)."""

    value: Any
    key_kind: str
    description: str = ""
    forbidden: tuple = ()


@dataclass(frozen=True)
class ListOf:
    item: Any
    description: str = ""


@dataclass(frozen=True)
class Either:
    """One rule (a mapping) or several (a list), chosen by the node's kind."""

    mapping: Record
    sequence: ListOf
    description: str = ""


def _s(desc, default=REQUIRED, **kw):
    return Key(Scalar("string", nullable=default is None, **kw), desc, default)


def _n(desc, default=REQUIRED, **kw):
    return Key(Scalar("number", nullable=default is None, **kw), desc, default)


def _b(desc, default=False):
    return Key(Scalar("boolean"), desc, default)


DESIGN = Record({
    "conductor_temp_c": _n("Conductor temperature the distance must hold at, °C "
                           "(null: not temperature-bound, e.g. a wind-swing check).", None),
    "ice": _b("True where the iced conductor (no wind) is one of the design states."),
    "wind": _b("True where the conductor is swung by the design wind."),
    "note": _s("The design condition in words, e.g. 'maximum calculated sag'.", None),
    "ice_mm": _n("Radial ice of the iced design state, mm (null: 10 mm, see docs/ANALYSIS.md).",
                 None, minimum=0),
    "ice_temp_c": _n("Conductor temperature of the iced design state, °C (null: -5 °C).", None),
    "wind_ms": _n("Design wind speed of a wind-swing check, m/s at 10 m (null: corridor.yaml "
                  "line.design_wind_ms, else the check is not judged).", None, minimum=0),
}, "Design condition: the conductor state under which the distance must hold.")

_RULE_COMMON = {
    "min_distance_m": _n("Required minimum distance, metres (> 0).", exclusive_minimum=0),
    "warning_margin_m": _n("Warning band above the minimum, metres (>= 0); a product "
                           "choice, not the standard's. Null: inherit from the voltage "
                           "class, then the file, then 0.", None, minimum=0),
    "design": Key(DESIGN, "Design condition of this rule; null: the file's "
                  "design_defaults for the check.", None),
    "source": _s("Source tag: V2 (two sources agree), V (one source), C (only another "
                 "project's configuration states it), or your own reference.", None),
    "note": _s("Free text shown with the rule (why it is shipped, which case it covers).", None),
    "voltage_adder": Key(Scalar("boolean", nullable=True),
                         "Voltage-adder files only: whether the adder is added to this "
                         "base distance (null: yes). An error in fixed tables.", None),
}

RULE = Record({
    "check": Key(Scalar("string", enum=CHECKS),
                 "What is measured: vertical (plumb line under the conductor), horizontal "
                 "(sideways, conductor at rest) or wind_swing (sideways, conductor swung)."),
    **_RULE_COMMON,
}, "One check of one object class.")

GROUND_RULE = Record(dict(_RULE_COMMON),
                     "Conductor-to-ground distance (class 'other', check vertical) for "
                     "one area type.")

GROUND = Record({
    "residential": Key(GROUND_RULE, "Residential areas.", None),
    "non_residential": Key(GROUND_RULE, "Non-residential areas (fields, farmland).", None),
    "hard_to_reach": Key(GROUND_RULE, "Areas hard to reach by vehicles or people.", None),
}, "Conductor to ground per area type; feeds object class 'other'.")

CLASSES = MapOf(
    Either(RULE, ListOf(RULE, "Several checks of one class (e.g. vertical and wind_swing).")),
    "name",
    "Object classes (building, tree, road, river or your own) -> one rule or a list. "
    "'other' is not listed here: it is the ground table.",
    forbidden=("other",))

VOLTAGE_CLASS = Record({
    "warning_margin_m": _n("Default warning margin of this voltage class, metres.", None,
                           minimum=0),
    "note": _s("Free text about this voltage class.", None),
    "ground": Key(GROUND, "Conductor-to-ground distances per area type.", None),
    "classes": Key(CLASSES, "Rules per object class.", None),
}, "The table of one voltage class.")

DESIGN_DEFAULTS = Record({c: Key(DESIGN, f"Default design condition of '{c}' rules.", None)
                          for c in CHECKS},
                         "Default design condition per check, used by rules that state none.")

GRADE_LEVEL = Record({
    "grade": _s("Grade name (lower case), listed most severe first.", pattern=CLASS_PATTERN),
    "below_fraction": _n("The grade applies below this fraction of the required distance "
                         "(ascending down the list).", exclusive_minimum=0),
}, "One severity grade.")

GRADING = Record({
    "source": _s("Where the grading comes from, or that it is a stated default."),
    "levels": Key(ListOf(GRADE_LEVEL, "Grades, most severe first."),
                  "Severity grades by measured / required distance."),
    "forecast_grade": _s("Grade of a tree that passes now but is due to break its rule "
                         "within forecast_years.", "forecast", pattern=CLASS_PATTERN),
    "forecast_years": _n("Forecast window of the growth forecast, years.", 3.0, minimum=0),
    "names_local": Key(MapOf(Key(Scalar("string"), ""), "name", "Grade -> local name."),
                       "Local names of the grades (e.g. DL/T 741's classes).", None),
}, "Severity grading of violations (issue 23).")

GROWTH = Record({
    "source": _s("Where the growth rates come from."),
    "default_m_per_year": _n("Growth rate of classes not listed, metres per year.", None, minimum=0),
    "classes": Key(MapOf(Key(Scalar("number", minimum=0), ""), "name", "Class -> metres per year."),
                   "Growth rate per object class, metres per year.", None),
}, "Vegetation growth rates for the growth forecast.")

FALL_IN = Record({
    "classes": Key(ListOf(Key(Scalar("string", pattern=CLASS_PATTERN), ""), "Class names."),
                   "Object classes that can fall into the line.", ["tree"]),
    "margin_check": Key(Scalar("string", enum=("wind_swing", "horizontal")),
                        "Which of the class's distances is the fall-in margin.", "wind_swing"),
    "note": _s("Free text about the fall-in check.", None),
}, "Fall-in risk: a tree is at risk where its height exceeds its horizontal distance to the "
   "nearest conductor minus the margin (the class's distance named by margin_check).")

ADDER = Record({
    "applies_above_kv": _n("Line-to-ground voltage (kV) above which the adder grows.", minimum=0),
    "mm_per_kv": _n("Adder in millimetres per kV of maximum line-to-ground voltage above "
                    "applies_above_kv.", minimum=0),
    "max_voltage_kv": Key(MapOf(Key(Scalar("number", exclusive_minimum=0), ""), "voltage",
                                "Nominal kV -> maximum operating kV (phase to phase), "
                                "e.g. from ANSI C84.1."),
                          "Maximum operating voltage per nominal voltage.", None),
    "max_voltage_factor": _n("Maximum voltage = nominal x this factor for voltages not in "
                             "max_voltage_kv.", 1.05, exclusive_minimum=0),
    "min_line_to_ground_kv": _n("Lowest maximum line-to-ground voltage (kV) the base "
                                "table covers.", 0.0, minimum=0),
    "max_line_to_ground_kv": _n("Highest maximum line-to-ground voltage (kV) the adder is "
                                "valid for.", None, exclusive_minimum=0),
    "altitude_above_m": _n("Altitude (m) above which the altitude adder applies.", 1000.0,
                           minimum=0),
    "altitude_step_m": _n("Altitude step, metres; every step begun counts.", 300.0,
                          exclusive_minimum=0),
    "altitude_fraction_per_step": _n("Fraction of the voltage adder added per altitude step.",
                                     0.0, minimum=0),
}, "Voltage adder: distance = base + (max line-to-ground kV - applies_above_kv) x mm_per_kv.")

_HEADER = {
    "format_version": Key(Scalar("number", enum=(FORMAT_VERSION,)),
                          "Version of this file format.", FORMAT_VERSION),
    "title": _s("Human title of the table."),
    "source": _s("Where the numbers come from (standard, clause, secondary sources)."),
    "condition": _s("The design condition of the table in words."),
    "warning_margin_m": _n("Default warning margin of every rule, metres.", None, minimum=0),
    "design_defaults": Key(DESIGN_DEFAULTS, "Default design condition per check.", None),
    "grading": Key(GRADING, "Severity grading (null: the stated default, docs/ANALYSIS.md).", None),
    "growth": Key(GROWTH, "Growth rates for the growth forecast (null: 0.3 m/year).", None),
    "fall_in": Key(FALL_IN, "Fall-in risk check (null: trees, wind-swing distance as margin).", None),
}

STANDARD_FILE = Record({
    "standard": _s("Standard id, lower case (e.g. gb50545); names the table in reports.",
                   pattern=ID_PATTERN),
    **_HEADER,
    "voltages": Key(MapOf(VOLTAGE_CLASS, "voltage", "Nominal voltage (kV) -> table."),
                    "Fixed tables per nominal voltage class (kV).", None),
    "base": Key(VOLTAGE_CLASS, "Voltage-adder files: the base table the adder is added to.", None),
    "voltage_adder": Key(ADDER, "Voltage-adder files: how the adder is computed.", None),
}, "A clearance standard: fixed tables per voltage, or a base table plus a voltage adder.",
    one_of_required=(("voltages",), ("base", "voltage_adder")))

PROFILE_VOLTAGE = Record({
    "warning_margin_m": _n("Default warning margin of this profile's rules here, metres.",
                           None, minimum=0),
    "note": _s("Free text about this voltage class.", None),
    "drop_classes": Key(ListOf(Key(Scalar("string", pattern=CLASS_PATTERN), "")),
                        "Classes of the base table removed in this profile.", None),
    "ground": Key(GROUND, "Ground rules replacing the base's, per area type.", None),
    "classes": Key(CLASSES, "Classes replacing the base's (all checks of a listed class).", None),
}, "Overrides of the base table at one voltage.")

PROFILE_FILE = Record({
    "profile": _s("Profile id, lower case (e.g. rs2022-220kv).", pattern=ID_PATTERN),
    "base": _s("Standard id (shipped) or path (relative to this file) of the base table."),
    **_HEADER,
    "voltages": Key(MapOf(PROFILE_VOLTAGE, "voltage", "Nominal voltage (kV) -> overrides."),
                    "Overrides per nominal voltage class; a voltage not listed is not "
                    "offered by the profile."),
}, "A named profile: a base standard with some classes overridden.")


# ---------------------------------------------------------------------------
# JSON Schema (draft 2020-12), generated from the declarations
# ---------------------------------------------------------------------------

def _schema(decl, description: str = "") -> dict:
    if isinstance(decl, Key):
        out = _schema(decl.type, decl.description)
        if decl.default is not REQUIRED and decl.default is not None:
            out["default"] = decl.default
        return out
    if isinstance(decl, Scalar):
        types = {"string": "string", "number": "number", "boolean": "boolean"}[decl.kind]
        out: dict = {"type": [types, "null"] if decl.nullable else types}
        if decl.minimum is not None:
            out["minimum"] = decl.minimum
        if decl.exclusive_minimum is not None:
            out["exclusiveMinimum"] = decl.exclusive_minimum
        if decl.enum is not None:
            out["enum"] = list(decl.enum) + ([None] if decl.nullable else [])
        if decl.pattern is not None:
            out["pattern"] = decl.pattern
    elif isinstance(decl, Record):
        out = {"type": "object",
               "properties": {k: _schema(v) for k, v in decl.keys.items()},
               "additionalProperties": False}
        req = [k for k, v in decl.keys.items() if v.default is REQUIRED]
        if req:
            out["required"] = req
        if decl.one_of_required:
            out["oneOf"] = []
            for group in decl.one_of_required:
                others = [k for g in decl.one_of_required if g is not group for k in g]
                out["oneOf"].append({"required": list(group),
                                     "not": {"anyOf": [{"required": [k]} for k in others]}})
        description = description or decl.description
    elif isinstance(decl, MapOf):
        names: dict = {"pattern": VOLTAGE_PATTERN if decl.key_kind == "voltage" else CLASS_PATTERN}
        if decl.forbidden:
            names["not"] = {"enum": list(decl.forbidden)}
        out = {"type": "object", "propertyNames": names, "minProperties": 1,
               "additionalProperties": _schema(decl.value)}
        description = description or decl.description
    elif isinstance(decl, ListOf):
        out = {"type": "array", "items": _schema(decl.item), "minItems": 1}
        description = description or decl.description
    elif isinstance(decl, Either):
        out = {"oneOf": [_schema(decl.mapping), _schema(decl.sequence)]}
        description = description or decl.description
    else:  # pragma: no cover - declarations are ours
        raise TypeError(decl)
    if description:
        out["description"] = description
    return out


def json_schema() -> dict:
    """JSON Schema (draft 2020-12) of a rule file: a standard or a profile.

    YAML mapping keys (e.g. voltage ``220``) are strings in JSON terms.
    """
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://clearance-engine.invalid/schema/rules-v1.json",
        "title": "clearance-engine rule file",
        "description": "A clearance table (standard) or a named profile over one; "
                       "see docs/RULES.md.",
        "oneOf": [_schema(STANDARD_FILE), _schema(PROFILE_FILE)],
    }


def declared_keys() -> set[str]:
    """Every key name the format declares (for the documentation check)."""
    seen: set[str] = set()

    def walk(decl):
        if isinstance(decl, Key):
            walk(decl.type)
        elif isinstance(decl, Record):
            for k, v in decl.keys.items():
                seen.add(k)
                walk(v)
        elif isinstance(decl, MapOf):
            walk(decl.value)
        elif isinstance(decl, ListOf):
            walk(decl.item)
        elif isinstance(decl, Either):
            walk(decl.mapping)
            walk(decl.sequence)

    walk(STANDARD_FILE)
    walk(PROFILE_FILE)
    return seen


def key_reference() -> str:
    """Markdown tables of every key (type, default, description), per section.

    docs/RULES.md embeds this text; a test keeps the two identical.
    """
    sections: list[tuple[str, Record]] = []
    seen: set[int] = set()

    def add(title, rec):
        if id(rec) not in seen:
            seen.add(id(rec))
            sections.append((title, rec))

    add("Standard file (top level)", STANDARD_FILE)
    add("Profile file (top level)", PROFILE_FILE)
    add("`design_defaults`", DESIGN_DEFAULTS)
    add("Voltage class (`voltages.<kV>`, `base`)", VOLTAGE_CLASS)
    add("Profile voltage class (`voltages.<kV>` of a profile)", PROFILE_VOLTAGE)
    add("`ground`", GROUND)
    add("Rule (`classes.<class>`, or each item of its list)", RULE)
    add("Ground rule (`ground.<area>`)", GROUND_RULE)
    add("`design`", DESIGN)
    add("`voltage_adder`", ADDER)
    add("`grading`", GRADING)
    add("Grade (`grading.levels[]`)", GRADE_LEVEL)
    add("`growth`", GROWTH)
    add("`fall_in`", FALL_IN)
    out = []
    for title, rec in sections:
        out += [f"### {title}", "", "| key | type | default | description |",
                "| --- | --- | --- | --- |"]
        for name, key in rec.keys.items():
            default = ("required" if key.default is REQUIRED else
                       "null" if key.default is None else f"`{json.dumps(key.default)}`")
            out.append(f"| `{name}` | {_type_name(key.type)} | {default} | {key.description} |")
        out.append("")
    return "\n".join(out)


def _type_name(decl) -> str:
    if isinstance(decl, Key):
        return _type_name(decl.type)
    if isinstance(decl, Scalar):
        text = decl.kind
        if decl.enum is not None:
            text = " \\| ".join(f"`{e}`" for e in decl.enum)
        if decl.exclusive_minimum is not None:
            text += f" > {decl.exclusive_minimum:g}"
        elif decl.minimum is not None:
            text += f" >= {decl.minimum:g}"
        return text + (" or null" if decl.nullable else "")
    if isinstance(decl, Record):
        return "mapping"
    if isinstance(decl, MapOf):
        return f"mapping {decl.key_kind} -> {_type_name(decl.value)}"
    if isinstance(decl, ListOf):
        return f"list of {_type_name(decl.item)}"
    if isinstance(decl, Either):
        return "rule or list of rules"
    return "?"  # pragma: no cover


# ---------------------------------------------------------------------------
# Strict parsing: YAML nodes (with line marks) checked against declarations
# ---------------------------------------------------------------------------

_MAX_NODES = 200_000     # guards against alias bombs


@dataclass
class _Parsed:
    path: str
    sha256: str
    raw: bytes
    kind: str                       # "standard" | "profile"
    data: dict
    lines: dict                     # key path -> 1-based line


class _Checker:
    def __init__(self, path: str, loader):
        self.path, self.loader = path, loader
        self.errors: list[RuleFileError] = []
        self.lines: dict[str, int] = {}
        self.visits = 0
        self.stack: list[int] = []

    def err(self, msg: str, node=None, key_path: str | None = None, suggestion=None, line=None):
        if line is None and node is not None:
            line = node.start_mark.line + 1
        self.errors.append(RuleFileError(msg, path=self.path, line=line,
                                         key_path=key_path or None, suggestion=suggestion))

    def scalar(self, node):
        """Construct a scalar with yaml.safe_load semantics."""
        return self.loader.construct_object(node, deep=True)

    def check(self, node, decl, kp: str):
        if isinstance(decl, Key):
            decl = decl.type
        if isinstance(decl, Either):
            decl = decl.sequence if isinstance(node, yaml.SequenceNode) else decl.mapping
        self.visits += 1
        if self.visits > _MAX_NODES:
            raise RuleFileError("file too large or recursive aliases", path=self.path,
                                line=node.start_mark.line + 1, key_path=kp or None)
        if id(node) in self.stack:
            raise RuleFileError("recursive alias", path=self.path,
                                line=node.start_mark.line + 1, key_path=kp or None)
        self.lines.setdefault(kp, node.start_mark.line + 1)
        self.stack.append(id(node))
        try:
            if isinstance(decl, Scalar):
                return self.check_scalar(node, decl, kp)
            if isinstance(decl, ListOf):
                if not isinstance(node, yaml.SequenceNode):
                    return self.wrong(node, "a list", kp)
                if not node.value:
                    self.err("must not be empty", node, kp)
                return [self.check(n, decl.item, f"{kp}[{i}]") for i, n in enumerate(node.value)]
            if isinstance(decl, Record):
                return self.check_record(node, decl, kp)
            if isinstance(decl, MapOf):
                return self.check_map(node, decl, kp)
            raise TypeError(decl)  # pragma: no cover
        finally:
            self.stack.pop()

    def wrong(self, node, want: str, kp: str):
        got = {yaml.MappingNode: "a mapping", yaml.SequenceNode: "a list"}.get(type(node))
        if got is None:
            try:
                value = self.scalar(node)
            except yaml.YAMLError:
                value = node.value
            got = "null" if value is None else f"{type(value).__name__} {value!r}"
        self.err(f"expected {want}, got {got}", node, kp)
        return _INVALID

    def check_scalar(self, node, decl: Scalar, kp: str):
        want = {"string": "a string", "number": "a number", "boolean": "true or false"}[decl.kind]
        if decl.nullable:
            want += " or null"
        if not isinstance(node, yaml.ScalarNode):
            return self.wrong(node, want, kp)
        try:
            value = self.scalar(node)
        except yaml.YAMLError as exc:
            self.err(f"cannot read value: {getattr(exc, 'problem', exc)}", node, kp)
            return _INVALID
        if value is None:
            if decl.nullable:
                return None
            return self.wrong(node, want, kp)
        ok = {"string": isinstance(value, str),
              "number": isinstance(value, (int, float)) and not isinstance(value, bool),
              "boolean": isinstance(value, bool)}[decl.kind]
        if not ok:
            return self.wrong(node, want, kp)
        if decl.kind == "number":
            if not math.isfinite(value):
                self.err(f"must be a finite number, got {value!r}", node, kp)
                return _INVALID
            if decl.minimum is not None and value < decl.minimum:
                self.err(f"must be >= {decl.minimum:g}, got {value:g}", node, kp)
                return _INVALID
            if decl.exclusive_minimum is not None and value <= decl.exclusive_minimum:
                self.err(f"must be > {decl.exclusive_minimum:g}, got {value:g}", node, kp)
                return _INVALID
            value = float(value)
        if decl.enum is not None and value not in decl.enum:
            choices = [str(c) for c in decl.enum]
            self.err(f"must be one of {', '.join(choices)}, got {value!r}", node, kp,
                     suggestion=closest(str(value), choices))
            return _INVALID
        if decl.pattern is not None and not re.match(decl.pattern, value):
            self.err(f"{value!r} does not match {decl.pattern}", node, kp)
            return _INVALID
        return value

    def items(self, node, kp: str, report: bool = True, depth: int = 0):
        """(key, key_node, value_node) of a mapping node, as safe_load sees it.

        Merge keys (``<<``) are resolved without mutating the node tree; an
        explicit key overrides a merged one; explicit duplicates are errors.
        """
        if depth > 50:
            raise RuleFileError("merge keys nested too deep", path=self.path,
                                line=node.start_mark.line + 1, key_path=kp or None)
        merged: dict[str, tuple] = {}
        own: dict[str, tuple] = {}
        for knode, vnode in node.value:
            if knode.tag == "tag:yaml.org,2002:merge":
                subs = vnode.value if isinstance(vnode, yaml.SequenceNode) else [vnode]
                for sub in reversed(subs):            # earlier maps take precedence
                    if not isinstance(sub, yaml.MappingNode):
                        self.err("a merge key (<<) needs a mapping or a list of mappings",
                                 sub, kp)
                        continue
                    for item in self.items(sub, kp, report=False, depth=depth + 1):
                        merged[str(item[0])] = item
                continue
            if not isinstance(knode, yaml.ScalarNode):
                if report:
                    self.err("a key must be a plain scalar", knode, kp)
                continue
            try:
                key = self.scalar(knode)
            except yaml.YAMLError as exc:
                if report:
                    self.err(f"cannot read key: {getattr(exc, 'problem', exc)}", knode, kp)
                continue
            name = str(key)
            if name in own:
                if report:
                    first = own[name][1].start_mark.line + 1
                    self.err(f"duplicate key '{name}' (first on line {first})", knode,
                             _join(kp, name))
                continue
            own[name] = (key, knode, vnode)
        return list({**merged, **own}.values())

    def check_record(self, node, decl: Record, kp: str):
        if not isinstance(node, yaml.MappingNode):
            return self.wrong(node, "a mapping", kp)
        out: dict = {}
        ok = True
        for key, knode, vnode in self.items(node, kp):
            name = str(key)
            if not isinstance(key, str) or name not in decl.keys:
                self.err(f"unknown key '{name}'", knode, _join(kp, name),
                         suggestion=closest(name, decl.keys))
                ok = False
                continue
            self.lines[_join(kp, name)] = knode.start_mark.line + 1
            value = self.check(vnode, decl.keys[name], _join(kp, name))
            ok &= value is not _INVALID
            out[name] = value
        for name, key in decl.keys.items():
            if name not in out:
                if key.default is REQUIRED:
                    self.err(f"missing required key '{name}'", node, _join(kp, name))
                    ok = False
                else:
                    out[name] = key.default
        if decl.one_of_required:
            given = {k for k, v in out.items() if v is not None}
            full = [g for g in decl.one_of_required if set(g) <= given]
            named = {k for g in decl.one_of_required for k in g} & given
            if len(full) != 1 or named - set(full[0]):
                forms = " or ".join("+".join(g) for g in decl.one_of_required)
                self.err(f"give exactly one of: {forms}", node, kp or None)
                ok = False
        return out if ok else _INVALID

    def check_map(self, node, decl: MapOf, kp: str):
        if not isinstance(node, yaml.MappingNode):
            return self.wrong(node, "a mapping", kp)
        if not node.value:
            self.err("must not be empty", node, kp)
        out: dict = {}
        ok = True
        numeric: dict[float, str] = {}
        for key, knode, vnode in self.items(node, kp):
            name = str(key)
            if decl.key_kind == "voltage":
                volt = _voltage_key(key)
                if volt is None:
                    self.err(f"'{name}' is not a voltage in kV (a positive number)", knode,
                             _join(kp, name))
                    ok = False
                    continue
                if volt in numeric:
                    self.err(f"voltage {volt:g} kV given twice ('{numeric[volt]}' and "
                             f"'{name}')", knode, _join(kp, name))
                    ok = False
                    continue
                numeric[volt] = name
            else:
                if not isinstance(key, str) or not re.match(CLASS_PATTERN, name):
                    self.err(f"'{name}' is not a class name (lower case, digits, _)", knode,
                             _join(kp, name))
                    ok = False
                    continue
                if name in decl.forbidden:
                    self.err(f"class '{name}' is the ground table: put it under 'ground'",
                             knode, _join(kp, name), suggestion="ground")
                    ok = False
                    continue
            self.lines[_join(kp, name)] = knode.start_mark.line + 1
            value = self.check(vnode, decl.value, _join(kp, name))
            ok &= value is not _INVALID
            out[name] = value
        return out if ok else _INVALID


class _Invalid:
    def __repr__(self):
        return "<invalid>"


_INVALID = _Invalid()


def _join(kp: str, name: str) -> str:
    return f"{kp}.{name}" if kp else name


def _voltage_key(key) -> float | None:
    if isinstance(key, bool):
        return None
    if isinstance(key, (int, float)):
        value = float(key)
    elif isinstance(key, str) and re.match(VOLTAGE_PATTERN, key):
        value = float(key)
    else:
        return None
    return value if math.isfinite(value) and value > 0 else None


def _line_of_position(text: str, position: int | None) -> int | None:
    if position is None:
        return None
    return text.count("\n", 0, position) + 1


_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)   # the C parser: 8 MB in about a second


def _parse_bytes(raw: bytes, path: str) -> tuple[_Parsed | None, list[RuleFileError]]:
    """Parse and check one file; returns (parsed or None, errors)."""
    sha = hashlib.sha256(raw).hexdigest()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        return None, [RuleFileError(f"not UTF-8 text ({exc.reason})", path=path, line=line)]
    try:
        limits.check_yaml_budget(text, limits.MAX_RULE_YAML_NODES)   # alias bombs and deep nesting: before any node tree
    except limits.LimitExceeded as exc:
        return None, [RuleFileError(str(exc), path=path, line=getattr(exc, "line", None))]
    loader = None
    try:
        try:
            loader = _LOADER(text)   # the reader checks characters here already
            root = loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            line = mark.line + 1 if mark is not None else None
            problem = exc.problem or exc.context or "malformed YAML"
            return None, [RuleFileError(f"malformed YAML: {problem}", path=path, line=line)]
        except RecursionError:
            return None, [RuleFileError("malformed YAML: nested too deep", path=path)]
        except yaml.YAMLError as exc:     # ReaderError: bad characters
            line = _line_of_position(text, getattr(exc, "position", None))
            reason = getattr(exc, "reason", None) or str(exc).splitlines()[0]
            return None, [RuleFileError(f"malformed YAML: {reason}", path=path, line=line)]
        if root is None or not isinstance(root, yaml.MappingNode):
            line = root.start_mark.line + 1 if root is not None else 1
            return None, [RuleFileError("a rule file is a mapping (standard: ... or "
                                        "profile: ...) at top level", path=path, line=line)]
        checker = _Checker(path, loader)
        keys = set()
        for knode, _ in root.value:
            if isinstance(knode, yaml.ScalarNode):
                keys.add(knode.value)
        kind = "profile" if "profile" in keys else "standard"
        try:
            data = checker.check(root, PROFILE_FILE if kind == "profile" else STANDARD_FILE, "")
        except RuleFileError as exc:
            return None, [exc]
        except RecursionError:
            return None, [RuleFileError("nesting too deep", path=path)]
        if checker.errors:
            return None, checker.errors
        return _Parsed(path, sha, raw, kind, data, checker.lines), []
    finally:
        if loader is not None:
            loader.dispose()


def _read(source) -> tuple[bytes, str]:
    """Bytes and display path of a file (a Path or an importlib Traversable).

    Bounded: a file over MAX_RULE_FILE_BYTES, a device or a FIFO is refused
    before anything is parsed (an endless device must not grow memory)."""
    try:
        if isinstance(source, (str, Path)):
            return limits.read_bounded(source, limits.MAX_RULE_FILE_BYTES, "rule file"), str(source)
        return source.read_bytes(), str(source)     # a shipped table inside the package
    except limits.LimitExceeded as exc:
        raise RuleFileError(str(exc), path=str(source)) from None
    except (OSError, UnicodeError) as exc:
        raise RuleFileError(f"cannot read rule file: {getattr(exc, 'strerror', None) or exc}",
                            path=str(source)) from None


def parse_file(source) -> _Parsed:
    """Parse and check one rule file; raises the first RuleFileError."""
    raw, path = _read(source)
    parsed, errors = _parse_bytes(raw, path)
    if errors:
        first = errors[0]
        if len(errors) > 1:
            first.add_note(f"({len(errors) - 1} more error(s); run 'clearance rules validate')")
        raise first
    return parsed


# ---------------------------------------------------------------------------
# Finding tables
# ---------------------------------------------------------------------------

def _looks_like_path(name: str) -> bool:
    return name.endswith((".yaml", ".yml")) or "/" in name or "\\" in name


def shipped_dir():
    return importlib.resources.files(RULESETS_PACKAGE)


def shipped_names() -> list[str]:
    """Ids of the shipped tables and profiles (file stems)."""
    return sorted(p.name[:-5] for p in shipped_dir().iterdir() if p.name.endswith(".yaml"))


def find_table(name: str | Path, relative_to: Path | None = None):
    """The file of a shipped table/profile id, or ``name`` itself if it is a path."""
    name_s = str(name)
    if isinstance(name, Path) or _looks_like_path(name_s):
        path = Path(name_s)
        if relative_to is not None and not path.is_absolute():
            path = relative_to / path
        if not path.exists():            # a device or FIFO exists: the bounded reader names what it is
            raise RuleFileError("no such rule file", path=str(path))
        return path
    candidate = shipped_dir() / f"{name_s}.yaml"
    if not candidate.is_file():
        names = shipped_names()
        raise RuleFileError(f"no shipped table or profile '{name_s}' (shipped: "
                            f"{', '.join(names)}; or give a path to a .yaml file)",
                            suggestion=closest(name_s, names))
    return candidate


# ---------------------------------------------------------------------------
# Resolving a table at one voltage
# ---------------------------------------------------------------------------

def _err(parsed: _Parsed, msg: str, kp: str | None, suggestion=None) -> RuleFileError:
    line = None
    probe = kp
    while probe:                     # nearest recorded ancestor
        if probe in parsed.lines:
            line = parsed.lines[probe]
            break
        probe = probe.rpartition(".")[0] if "." in probe else ""
    return RuleFileError(msg, path=parsed.path, line=line, key_path=kp, suggestion=suggestion)


def _pick_voltage(parsed: _Parsed, voltages: dict, voltage_kv: float, what: str) -> str:
    for name in voltages:
        if abs(float(name) - voltage_kv) < 1e-6:
            return name
    names = list(voltages)
    near = min(names, key=lambda n: abs(float(n) - voltage_kv)) if names else None
    raise _err(parsed, f"{what} has no {voltage_kv:g} kV class (it has: "
                       f"{', '.join(f'{float(n):g}' for n in names)} kV)", "voltages",
               suggestion=near)


def _design(spec: dict | None, defaults: list[dict | None], check: str) -> DesignCondition:
    if spec is not None:
        return DesignCondition(**spec)
    for dd in defaults:
        if dd and dd.get(check):
            return DesignCondition(**dd[check])
    return DesignCondition()


def _margin(*candidates) -> float:
    for value in candidates:
        if value is not None:
            return float(value)
    return 0.0


def _rule_specs(classes: dict | None, kp: str):
    """(class, index or None, spec, key path) for every rule listed."""
    for cname, spec in (classes or {}).items():
        if isinstance(spec, list):
            for i, item in enumerate(spec):
                yield cname, item, f"{kp}.{cname}[{i}]"
        else:
            yield cname, spec, f"{kp}.{cname}"


class _Ctx:
    """Inheritance chain for margins and design defaults (profile first)."""

    def __init__(self, docs_and_entries):
        self.margins = []
        self.designs = []
        for doc, entry in docs_and_entries:
            self.margins.append(entry.get("warning_margin_m") if entry else None)
        for doc, _ in docs_and_entries:
            self.margins.append(doc.get("warning_margin_m"))
            self.designs.append(doc.get("design_defaults"))


def _build_rules(parsed: _Parsed, entry: dict, kp: str, ctx: _Ctx, adder_m: float | None):
    rules: dict[tuple[str, str], ClassRule] = {}
    for cname, spec, rkp in _rule_specs(entry.get("classes"), f"{kp}.classes"):
        key = (cname, spec["check"])
        if key in rules:
            raise _err(parsed, f"duplicate rule: class '{cname}' has check '{spec['check']}' "
                               f"twice", f"{rkp}.check")
        rules[key] = _make_rule(parsed, cname, spec["check"], spec, rkp, ctx, adder_m)
    ground = {}
    for area, spec in (entry.get("ground") or {}).items():
        if spec is not None:
            ground[area] = _make_rule(parsed, "other", "vertical", spec,
                                      f"{kp}.ground.{area}", ctx, adder_m)
    return rules, ground


def _make_rule(parsed, cname, check, spec, rkp, ctx: _Ctx, adder_m) -> ClassRule:
    dist = spec["min_distance_m"]
    if adder_m is None:
        if spec.get("voltage_adder") is not None:
            raise _err(parsed, "voltage_adder is only allowed in voltage-adder files "
                               "(with base: and voltage_adder:)", f"{rkp}.voltage_adder")
    elif spec.get("voltage_adder") is not False:
        dist = dist + adder_m
    return ClassRule(object_class=cname, check=check, min_distance_m=float(dist),
                     warning_margin_m=_margin(spec["warning_margin_m"], *ctx.margins),
                     design=_design(spec["design"], ctx.designs, check),
                     source=spec["source"], note=spec["note"])


def voltage_adder_m(adder: dict, voltage_kv: float, altitude_m: float | None = None,
                    *, parsed: _Parsed | None = None) -> float:
    """The adder (m) for a nominal phase-to-phase voltage, per the file's ``voltage_adder``.

    Maximum voltage from ``max_voltage_kv`` (ANSI C84.1) or nominal x
    ``max_voltage_factor``; line to ground = maximum / sqrt(3); every altitude
    step begun above ``altitude_above_m`` adds ``altitude_fraction_per_step``
    of the voltage adder.
    """
    table = {float(k): v for k, v in (adder.get("max_voltage_kv") or {}).items()}
    max_kv = next((v for k, v in table.items() if abs(k - voltage_kv) < 1e-6), None)
    if max_kv is None:
        max_kv = voltage_kv * adder["max_voltage_factor"]
    ltg_kv = max_kv / math.sqrt(3.0)
    lo, hi = adder["min_line_to_ground_kv"], adder["max_line_to_ground_kv"]
    if ltg_kv < lo or (hi is not None and ltg_kv > hi):
        msg = (f"{voltage_kv:g} kV (max {max_kv:g} kV, {ltg_kv:.1f} kV to ground) is outside "
               f"the table's range of {lo:g}-{hi if hi is not None else 'inf'} kV to ground")
        if parsed is None:
            raise RuleFileError(msg, key_path="voltage_adder")
        raise _err(parsed, msg, "voltage_adder")
    adder_m = max(0.0, ltg_kv - adder["applies_above_kv"]) * adder["mm_per_kv"] / 1000.0
    if altitude_m is not None and altitude_m > adder["altitude_above_m"]:
        steps = math.ceil((altitude_m - adder["altitude_above_m"]) / adder["altitude_step_m"])
        adder_m *= 1.0 + adder["altitude_fraction_per_step"] * steps
    return adder_m


def _combined_sha256(*raws: bytes) -> str:
    """sha256 over length-prefixed file bytes (base first, then profile)."""
    h = hashlib.sha256()
    for raw in raws:
        h.update(f"{len(raw)}:".encode())
        h.update(raw)
    return h.hexdigest()


def _resolve_standard(parsed: _Parsed, voltage_kv: float, altitude_m: float | None):
    """(entry, key path, rules dict, ground dict, adder_m) of a standard at a voltage."""
    doc = parsed.data
    if doc["voltages"] is not None:
        vname = _pick_voltage(parsed, doc["voltages"], voltage_kv, f"table '{doc['standard']}'")
        entry, kp, adder_m = doc["voltages"][vname], f"voltages.{vname}", None
    else:
        entry, kp = doc["base"], "base"
        adder_m = voltage_adder_m(doc["voltage_adder"], voltage_kv, altitude_m, parsed=parsed)
    rules, ground = _build_rules(parsed, entry, kp, _Ctx([(doc, entry)]), adder_m)
    if not rules and not ground:
        raise _err(parsed, "voltage class has no rules (give ground: and/or classes:)", kp)
    return entry, kp, rules, ground, adder_m


def _apply_profile(prof: _Parsed, base: _Parsed, base_entry: dict, voltage_kv: float,
                   rules: dict, ground: dict):
    doc = prof.data
    vname = _pick_voltage(prof, doc["voltages"], voltage_kv, f"profile '{doc['profile']}'")
    entry, kp = doc["voltages"][vname], f"voltages.{vname}"
    present = sorted({c for c, _ in rules})
    for i, cname in enumerate(entry["drop_classes"] or []):
        if cname not in present:
            raise _err(prof, f"class '{cname}' is not in the base table at {voltage_kv:g} kV "
                             f"(it has: {', '.join(present)})", f"{kp}.drop_classes[{i}]",
                       suggestion=closest(cname, present))
        rules = {k: v for k, v in rules.items() if k[0] != cname}
    ctx = _Ctx([(doc, entry), (base.data, base_entry)])
    new_rules, new_ground = _build_rules(prof, entry, kp, ctx, None)
    replaced = {c for c, _ in new_rules}
    rules = {k: v for k, v in rules.items() if k[0] not in replaced}
    rules.update(new_rules)
    ground = {**ground, **new_ground}
    return rules, ground


def load_ruleset(standard: str | None, voltage_kv: float, profile: str | None = None,
                 path: str | Path | None = None, altitude_m: float | None = None) -> RuleSet:
    """The resolved table of ``standard`` (id or path) at nominal ``voltage_kv``.

    standard:   shipped id (``gb50545``, ``nesc-c2-2017``), a path to a rule
                file, or a shipped/path profile (then its base is loaded).
    voltage_kv: nominal phase-to-phase voltage, kV.
    profile:    profile id or path applied over the standard.
    path:       read the standard from this file instead (``standard`` may then
                be None or must equal the file's id).
    altitude_m: line altitude above sea level, metres; only voltage-adder
                tables use it (altitude adder).
    Raises RuleFileError for any invalid file or a voltage the table lacks.
    """
    try:
        voltage_kv = float(voltage_kv)
    except (TypeError, ValueError):
        raise RuleFileError(f"voltage must be a number in kV, got {voltage_kv!r}") from None
    if not math.isfinite(voltage_kv) or voltage_kv <= 0:
        raise RuleFileError(f"voltage must be a positive number in kV, got {voltage_kv!r}")
    if altitude_m is not None and not math.isfinite(float(altitude_m)):
        raise RuleFileError(f"altitude must be a finite number in metres, got {altitude_m!r}")

    if path is None and not standard:
        raise RuleFileError("name a standard (shipped id or path to a rule file)")
    parsed = parse_file(find_table(Path(path) if path is not None else standard))
    file_id = parsed.data.get("standard") or parsed.data.get("profile")
    if path is not None and standard and standard not in (file_id, str(path)):
        raise _err(parsed, f"file states '{file_id}', not '{standard}'", "standard")
    prof = None
    if parsed.kind == "profile":
        if profile is not None:
            raise _err(parsed, "is itself a profile: give its base as the standard, or no "
                               "rule profile", "profile")
        prof = parsed
        parsed = parse_file(_find_base(prof))
    elif profile is not None:
        prof = parse_file(find_table(profile))
        if prof.kind != "profile":
            raise _err(prof, "is a standard, not a profile (a profile file has 'profile:' "
                             "and 'base:')", None)
    if prof is not None:
        if parsed.kind != "standard":
            raise _err(prof, "the base of a profile must be a standard, not another profile",
                       "base")
        base_id = parsed.data["standard"]
        if prof.data["base"] != base_id and not _looks_like_path(prof.data["base"]):
            raise _err(prof, f"profile is for '{prof.data['base']}', not '{base_id}'", "base")
        if _looks_like_path(prof.data["base"]):
            want = parse_file(_find_base(prof))
            if want.sha256 != parsed.sha256:
                raise _err(prof, f"profile is for '{prof.data['base']}', not '{parsed.path}'",
                           "base")

    entry, _, rules, ground, adder_m = _resolve_standard(parsed, voltage_kv, altitude_m)
    sha = parsed.sha256
    if prof is not None:
        rules, ground = _apply_profile(prof, parsed, entry, voltage_kv, rules, ground)
        sha = _combined_sha256(parsed.raw, prof.raw)
    uses_altitude = adder_m is not None and altitude_m is not None
    head = prof.data if prof is not None else parsed.data
    # a profile states its own analysis keys or inherits the base's
    pick = {k: head.get(k) if head.get(k) is not None else parsed.data.get(k)
            for k in ("grading", "growth", "fall_in")}
    grading = _grading(prof if prof is not None and head.get("grading") is not None else parsed,
                       pick["grading"])
    growth = pick["growth"] or {}
    return RuleSet(
        standard=parsed.data["standard"], title=head["title"], source=head["source"],
        voltage_kv=voltage_kv, profile=prof.data["profile"] if prof is not None else None,
        file_path=prof.path if prof is not None else parsed.path, file_sha256=sha,
        rules=tuple(rules.values()),
        ground_by_area={a: ground[a] for a in AREAS if a in ground},
        condition=head["condition"], adder_m=adder_m,
        altitude_m=float(altitude_m) if uses_altitude else None,
        grading=grading, growth_m_per_year={k: float(v) for k, v in (growth.get("classes") or {}).items()},
        growth_default_m_per_year=growth.get("default_m_per_year"), growth_source=growth.get("source"),
        fall_in=pick["fall_in"])


def _grading(parsed: _Parsed, spec: dict | None):
    """analysis.grading.GradingTable of a file's ``grading`` (None: not stated)."""
    if spec is None:
        return None
    from .analysis.grading import GradeLevel, GradingTable

    levels = tuple(GradeLevel(lv["grade"], float(lv["below_fraction"])) for lv in spec["levels"])
    names = [lv.name for lv in levels] + [spec["forecast_grade"]]
    if len(set(names)) != len(names):
        raise _err(parsed, "grade names must be distinct (forecast_grade included)", "grading.levels")
    try:
        return GradingTable(levels, spec["forecast_grade"], float(spec["forecast_years"]), spec["source"],
                            dict(spec["names_local"] or {}))
    except ValueError as exc:
        raise _err(parsed, str(exc), "grading.levels") from None


def _find_base(prof: _Parsed):
    """The base file of a profile; a missing one is the profile's error."""
    try:
        return find_table(prof.data["base"], _dir_of(prof.path))
    except RuleFileError as exc:
        raise _err(prof, f"base not found: {exc}", "base", suggestion=exc.suggestion) from None


def _dir_of(path: str) -> Path | None:
    p = Path(path)
    return p.parent if p.parent != Path("") else None


def validate_file(path: str | Path) -> list[RuleFileError]:
    """Every error of one rule file (empty: valid).

    Structure first; then each voltage class is resolved (a profile against its
    base) so duplicate checks and base mismatches show up too.
    """
    try:
        raw, shown = _read(Path(path))
    except RuleFileError as exc:
        return [exc]
    parsed, errors = _parse_bytes(raw, shown)
    if errors:
        return errors
    try:
        _grading(parsed, parsed.data.get("grading"))
        if parsed.kind == "profile":
            for vname in parsed.data["voltages"]:
                load_ruleset(None, float(vname), path=path)
        elif parsed.data["voltages"] is not None:
            for vname in parsed.data["voltages"]:
                _resolve_standard(parsed, float(vname), None)
        else:
            rules_, ground = _build_rules(parsed, parsed.data["base"], "base",
                                          _Ctx([(parsed.data, parsed.data["base"])]), 0.0)
            if not rules_ and not ground:
                raise _err(parsed, "base table has no rules (give ground: and/or classes:)",
                           "base")
    except RuleFileError as exc:
        return [exc]
    return []


def table_info(name: str | Path) -> dict:
    """Id, kind, title and voltages of one rule file (shipped id or path)."""
    parsed = parse_file(find_table(name))
    d = parsed.data
    volts = [float(v) for v in d["voltages"]] if d.get("voltages") else None
    return {"id": d.get("standard") or d.get("profile"), "kind": parsed.kind,
            "base": d.get("base") if parsed.kind == "profile" else None,
            "title": d["title"], "voltages_kv": volts,
            "voltage_adder": parsed.kind == "standard" and d["voltages"] is None,
            "path": parsed.path, "sha256": parsed.sha256}


# ---------------------------------------------------------------------------
# Presenting a table, and writing a starter file
# ---------------------------------------------------------------------------

def _rule_dict(rule: ClassRule) -> dict:
    d = rule.design
    return {"object_class": rule.object_class, "check": rule.check,
            "min_distance_m": rule.min_distance_m, "warning_margin_m": rule.warning_margin_m,
            "design": {"conductor_temp_c": d.conductor_temp_c, "ice": d.ice, "wind": d.wind,
                       "note": d.note, "ice_mm": d.ice_mm, "ice_temp_c": d.ice_temp_c, "wind_ms": d.wind_ms},
            "source": rule.source, "note": rule.note}


def ruleset_to_dict(rs: RuleSet) -> dict:
    """JSON-ready form of a resolved table."""
    return {"id": rs.id, "standard": rs.standard, "profile": rs.profile,
            "voltage_kv": rs.voltage_kv, "title": rs.title, "source": rs.source,
            "condition": rs.condition, "file_path": rs.file_path, "file_sha256": rs.file_sha256,
            "adder_m": rs.adder_m, "altitude_m": rs.altitude_m,
            "rules": [_rule_dict(r) for r in rs.rules],
            "ground_by_area": {a: _rule_dict(r) for a, r in rs.ground_by_area.items()},
            "grading": None if rs.grading is None else {
                "source": rs.grading.source, "order": rs.grading.order,
                "levels": [{"grade": lv.name, "below_fraction": lv.below_fraction} for lv in rs.grading.levels],
                "forecast_grade": rs.grading.forecast_grade, "forecast_years": rs.grading.forecast_years,
                "names_local": dict(rs.grading.names_local)},
            "growth": {"source": rs.growth_source, "default_m_per_year": rs.growth_default_m_per_year,
                       "classes": dict(rs.growth_m_per_year)},
            "fall_in": rs.fall_in}


def format_table(rs: RuleSet) -> str:
    """A readable table: class, check, distance, margin, condition, source tag."""
    rows = [(r.object_class, r.check, r) for r in rs.rules]
    rows += [(f"other ({area})", "vertical", r) for area, r in rs.ground_by_area.items()]
    head = ("class", "check", "min_m", "margin_m", "condition", "source")
    body = [(c, k, _num(r.min_distance_m), _num(r.warning_margin_m),
             r.design.describe(), r.source or "-") for c, k, r in rows]
    widths = [max(len(str(x[i])) for x in [head, *body]) for i in range(len(head))]
    num = {2, 3}

    def fmt(row):
        return "  ".join(str(v).rjust(w) if i in num else str(v).ljust(w)
                         for i, (v, w) in enumerate(zip(row, widths))).rstrip()

    lines = [f"table: {rs.id}", f"title: {rs.title}", f"source: {rs.source}",
             f"condition: {rs.condition}"]
    if rs.adder_m is not None:
        alt = f" at {rs.altitude_m:g} m altitude" if rs.altitude_m is not None else ""
        lines.append(f"voltage adder: +{rs.adder_m:.3f} m{alt} (included in min_m)")
    lines += ["", fmt(head), fmt(tuple("-" * w for w in widths))]
    lines += [fmt(row) for row in body]
    lines += ["", "source tags: V2 two sources agree, V one source, C only another project's "
                  "configuration (see the file's comments)"]
    absent = [c for c in ("building", "tree", "road", "river") if c not in rs.classes()]
    if not rs.ground_by_area:
        absent.append("other")
    if absent:
        lines += ["", f"no rule (judged unverified): {', '.join(absent)}"]
    return "\n".join(lines)


def _num(x: float) -> str:
    """Metres with 2 decimals, 3 where the third is not 0 (e.g. 6.835)."""
    text = f"{x:.3f}"
    return text[:-1] if text.endswith("0") else text


def _y(value) -> str:
    """A YAML scalar (JSON is valid YAML flow)."""
    if isinstance(value, float):
        return repr(value)
    return json.dumps(value, ensure_ascii=False)


def _design_yaml(d: DesignCondition, indent: str) -> list[str]:
    ice = "" if d.ice_mm is None and d.ice_temp_c is None else \
        f", ice_mm: {_y(d.ice_mm)}, ice_temp_c: {_y(d.ice_temp_c)}"
    wind = "" if d.wind_ms is None else f", wind_ms: {_y(d.wind_ms)}"
    return [f"{indent}design: {{conductor_temp_c: {_y(d.conductor_temp_c)}, ice: {_y(d.ice)}, "
            f"wind: {_y(d.wind)}, note: {_y(d.note)}{ice}{wind}}}"]


def _rule_yaml(r: ClassRule, indent: str, first: str = "", with_check=True) -> list[str]:
    out = []
    keys = []
    if with_check:
        keys.append(f"check: {r.check}")
    # 0.1 mm: the adder leaves long decimals that mean nothing in the field.
    keys += [f"min_distance_m: {_y(round(r.min_distance_m, 4))}",
             f"warning_margin_m: {_y(r.warning_margin_m)}"]
    for i, k in enumerate(keys):
        out.append((first if i == 0 else indent) + k)
    out += _design_yaml(r.design, indent)
    out.append(f"{indent}source: {_y(r.source)}")
    if r.note:
        out.append(f"{indent}note: {_y(r.note)}")
    return out


def _analysis_yaml(rs: RuleSet) -> list[str]:
    """The table's grading, growth and fall-in keys, as the file stated them."""
    out = []
    g = rs.grading
    if g is not None:
        out += ["grading:", f"  source: {_y(g.source)}", "  levels:"]
        out += [f"    - {{grade: {_y(lv.name)}, below_fraction: {_y(lv.below_fraction)}}}" for lv in g.levels]
        out += [f"  forecast_grade: {_y(g.forecast_grade)}", f"  forecast_years: {_y(g.forecast_years)}"]
        if g.names_local:
            out.append("  names_local: {" + ", ".join(f"{_y(k)}: {_y(v)}" for k, v in g.names_local.items()) + "}")
    if rs.growth_source is not None:
        out += ["growth:", f"  source: {_y(rs.growth_source)}",
                f"  default_m_per_year: {_y(rs.growth_default_m_per_year)}"]
        if rs.growth_m_per_year:
            out.append("  classes: {" + ", ".join(f"{k}: {_y(v)}" for k, v in rs.growth_m_per_year.items()) + "}")
    if rs.fall_in is not None:
        out += ["fall_in:", f"  classes: [{', '.join(rs.fall_in['classes'])}]",
                f"  margin_check: {rs.fall_in['margin_check']}", f"  note: {_y(rs.fall_in.get('note'))}"]
    return out


def starter_yaml(rs: RuleSet, standard_id: str | None = None) -> str:
    """A self-contained custom rule file copied from one resolved table.

    Every rule states its margin and design condition, so the file reads on
    its own; it validates as written.
    """
    sid = standard_id or f"custom-{rs.standard}" + (f"-{rs.profile}" if rs.profile else "")
    if not re.match(ID_PATTERN, sid):
        raise RuleFileError(f"table id {sid!r} does not match {ID_PATTERN}", key_path="standard")
    v = f"{rs.voltage_kv:g}"
    lines = [
        "# Custom clearance table (format: docs/RULES.md; check it with",
        "#   clearance rules validate THIS_FILE).",
        f"# Copied from {rs.id}.",
        "# Warning margins are product choices, not the standard's.",
    ]
    if rs.adder_m is not None:
        lines.append(f"# Voltage adder of {rs.adder_m:.3f} m already included at {v} kV.")
    lines += [
        "format_version: 1",
        f"standard: {_y(sid)}",
        f"title: {_y('Custom table from ' + rs.title)}",
        f"source: {_y(rs.source)}",
        f"condition: {_y(rs.condition or 'state the design condition here')}",
    ]
    lines += _analysis_yaml(rs)
    lines += [
        "voltages:",
        f"  \"{v}\":",
    ]
    if rs.ground_by_area:
        lines.append("    ground:")
        for area, r in rs.ground_by_area.items():
            lines.append(f"      {area}:")
            lines += _rule_yaml(r, "        ", "        ", with_check=False)
    by_class: dict[str, list[ClassRule]] = {}
    for r in rs.rules:
        by_class.setdefault(r.object_class, []).append(r)
    if by_class:
        lines.append("    classes:")
        for cname, rules in by_class.items():
            lines.append(f"      {cname}:")
            for r in rules:
                lines += _rule_yaml(r, "          ", "        - ")
    if not rs.ground_by_area and not by_class:  # pragma: no cover - tables are never empty
        lines.append("    classes: {}")
    return "\n".join(lines) + "\n"

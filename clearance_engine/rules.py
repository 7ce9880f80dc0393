"""Clearance rule tables: strict YAML -> frozen, resolved tables.

CONTRACT (used by judge, store, CLI; keep these names and signatures):

    ClassRule      one object class's requirement at one voltage
    RuleSet        the resolved table for one standard (+profile) and voltage
    load_ruleset(standard: str, voltage_kv: float, profile: str | None = None,
                 path: str | Path | None = None) -> RuleSet
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .records import DEFAULT_AREA

CHECKS = ("vertical", "horizontal", "wind_swing")


@dataclass(frozen=True)
class DesignCondition:
    """Conductor state the rule must hold under (e.g. maximum sag at 40 °C)."""

    conductor_temp_c: float | None = None
    ice: bool = False
    wind: bool = False
    note: str | None = None


@dataclass(frozen=True)
class ClassRule:
    object_class: str
    check: str                      # one of CHECKS
    min_distance_m: float
    warning_margin_m: float = 0.0
    design: DesignCondition = field(default_factory=DesignCondition)
    source: str | None = None       # note / source tag (V2, V, C ...)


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

    @property
    def id(self) -> str:
        """Names the table in every report: standard, profile, voltage, hash."""
        prof = f"/{self.profile}" if self.profile else ""
        return f"{self.standard}{prof}@{self.voltage_kv:g}kV#sha256:{self.file_sha256[:12]}"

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

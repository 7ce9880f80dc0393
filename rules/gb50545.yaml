# GB 50545-2010, Code for design of 110 kV ~ 750 kV overhead transmission
# lines, with the power-facility protection rules.
#
# Values and tags from ../shared/docs/clearance-standards.md (secondary
# sources quoting the standard; the primary text is paywalled):
#   V2 = two independent sources agree, V = one source states it,
#   C  = only another project's configuration file states it.
# C values are shipped only where marked "C value" in a comment below.
# A class the sources give no number for at a voltage is left out: the
# judge then reports it as unverified instead of guessing.
# Warning margins are product choices (0.5 m up to 220 kV, 1.0 m above),
# not part of the standard.
format_version: 1
standard: gb50545
title: "GB 50545-2010 Code for design of 110 kV-750 kV overhead transmission lines"
source: >-
  GB 50545-2010 (conductor-to-ground, building, tree and crossing distances)
  and the power-facility protection rules, as quoted by secondary sources;
  tags per docs/clearance-standards.md
condition: >-
  Vertical distances at maximum calculated sag (conductor at 40 °C, or iced
  with no wind); sideways distances at maximum wind swing. Large crossings and
  railway / expressway crossings with spans over 200 m: at the conductor's
  allowed temperature (70 °C), which this table does not cover.
# Iced state: GB 50545 designs the iced conductor at -5 °C without wind; 10 mm
# is the light-ice zone's design ice (recalled, not checked against the primary
# text): set ice_mm for the line's zone.
design_defaults:
  vertical: {conductor_temp_c: 40.0, ice: true, wind: false,
             note: "maximum sag", ice_mm: 10.0, ice_temp_c: -5.0}
  # Design wind: GB 50545-2010 4.0.1 sets the basic wind speed (10 m height,
  # 30-year return) of 110-330 kV lines at no less than 23.5 m/s and of 500-750 kV
  # at no less than 27 m/s (recalled, not checked against the primary text); the
  # 500 kV rows below state 27 m/s. A line's own design wind goes in corridor.yaml
  # (line.design_wind_ms) and wins over these.
  wind_swing: {conductor_temp_c: null, ice: false, wind: true,
               note: "maximum wind swing", wind_ms: 23.5}

# Severity grades. The class names are DL/T 741's defect classes; DL/T 741
# defines them by consequence, not by a fraction of the required distance, so
# the fractions are the product's stated default (issue 23).
grading:
  source: >-
    DL/T 741 (overhead line operation code) defect classes (危急 / 严重 / 一般
    缺陷) with the stated default thresholds: critical below 50 %, serious
    below 80 %, general below 100 % of the required distance
  levels:
    - {grade: critical, below_fraction: 0.5}
    - {grade: serious, below_fraction: 0.8}
    - {grade: general, below_fraction: 1.0}
  forecast_grade: forecast
  forecast_years: 3
  names_local: {critical: 危急缺陷, serious: 严重缺陷, general: 一般缺陷}
growth:
  source: >-
    0.3 m/year, the default tree growth of peer software
    (docs/clearance-standards.md, vegetation guidance); no per-species rate
    with a source is shipped
  default_m_per_year: 0.3
fall_in:
  classes: [tree]
  margin_check: wind_swing
  note: "margin: the tree's wind-swing distance of this table"

voltages:
  "110":
    warning_margin_m: 0.5
    ground:
      residential: {min_distance_m: 7.0, source: V2}
      non_residential: {min_distance_m: 6.0, source: V2}
      hard_to_reach: {min_distance_m: 5.0, source: V2}
    classes:
      building:
        - {check: vertical, min_distance_m: 5.0, source: V}
        - {check: wind_swing, min_distance_m: 4.0, source: V2,
           note: "edge conductor to building"}
      tree:
        - {check: vertical, min_distance_m: 4.0, source: V,
           note: "to the tree's natural growth height"}
        - {check: wind_swing, min_distance_m: 3.5, source: V}
      road:
        - {check: vertical, min_distance_m: 7.0, source: V, note: "to the road surface"}

  "220":
    warning_margin_m: 0.5
    ground:
      residential: {min_distance_m: 7.5, source: V2}
      non_residential: {min_distance_m: 6.5, source: V2}
      hard_to_reach: {min_distance_m: 5.5, source: V2}
    classes:
      building:
        - {check: vertical, min_distance_m: 6.0, source: V2}
        - {check: wind_swing, min_distance_m: 5.0, source: V2,
           note: "edge conductor to building"}
      tree:
        - {check: vertical, min_distance_m: 4.5, source: V2,
           note: "to the tree's natural growth height"}
        - {check: wind_swing, min_distance_m: 4.0, source: V2}
      # C value: only another project's configuration states it (fruit
      # trees, crops, urban greenery, street trees).
      street_tree:
        - {check: vertical, min_distance_m: 3.5, source: C,
           note: "fruit trees, crops, urban greenery, street trees (C value)"}
      road:
        - {check: vertical, min_distance_m: 8.0, source: V2, note: "to the road surface"}
      # C value: navigable river, to the 5-year flood level (not the water
      # surface at survey time).
      river:
        - {check: vertical, min_distance_m: 7.0, source: C,
           note: "navigable river, to the 5-year flood level (C value)"}
      # C value: non-navigable river, to the 100-year flood level.
      river_non_navigable:
        - {check: vertical, min_distance_m: 4.0, source: C,
           note: "non-navigable river, to the 100-year flood level (C value)"}

  "330":
    warning_margin_m: 1.0
    ground:
      residential: {min_distance_m: 8.5, source: V2}
      non_residential: {min_distance_m: 7.5, source: V2}
      hard_to_reach: {min_distance_m: 6.5, source: V2}
    classes:
      building:
        - {check: vertical, min_distance_m: 7.0, source: V}
        - {check: wind_swing, min_distance_m: 6.0, source: V2,
           note: "edge conductor to building"}
      tree:
        - {check: vertical, min_distance_m: 5.5, source: V,
           note: "to the tree's natural growth height"}
        - {check: wind_swing, min_distance_m: 5.0, source: V}
      road:
        - {check: vertical, min_distance_m: 9.0, source: V, note: "to the road surface"}

  "500":
    warning_margin_m: 1.0
    ground:
      residential: {min_distance_m: 14.0, source: V}
      non_residential: {min_distance_m: 11.0, source: V}
      hard_to_reach: {min_distance_m: 8.5, source: V}
    classes:
      building:
        - {check: vertical, min_distance_m: 9.0, source: V2}
        - {check: wind_swing, min_distance_m: 8.5, source: V2,
           note: "edge conductor to building",
           design: {wind: true, wind_ms: 27.0, note: "maximum wind swing"}}
      tree:
        - {check: vertical, min_distance_m: 7.0, source: V2,
           note: "to the tree's natural growth height"}
        - {check: wind_swing, min_distance_m: 7.0, source: V2,
           design: {wind: true, wind_ms: 27.0, note: "maximum wind swing"}}
      # C value: only another project's configuration states it.
      street_tree:
        - {check: vertical, min_distance_m: 7.0, source: C,
           note: "fruit trees, crops, urban greenery, street trees (C value)"}
      road:
        - {check: vertical, min_distance_m: 14.0, source: V2, note: "to the road surface"}
      # C values: rivers, to the flood levels named in the notes.
      river:
        - {check: vertical, min_distance_m: 9.5, source: C,
           note: "navigable river, to the 5-year flood level (C value)"}
      river_non_navigable:
        - {check: vertical, min_distance_m: 6.5, source: C,
           note: "non-navigable river, to the 100-year flood level (C value)"}

  "750":
    # The sources give only buildings and roads at 750 kV: ground, trees,
    # rivers and wind swing stay absent (judged unverified).
    warning_margin_m: 1.0
    classes:
      building:
        - {check: vertical, min_distance_m: 11.5, source: V}
      road:
        - {check: vertical, min_distance_m: 19.5, source: V, note: "to the road surface"}

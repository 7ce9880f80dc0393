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
design_defaults:
  vertical: {conductor_temp_c: 40.0, ice: true, wind: false,
             note: "maximum sag"}
  wind_swing: {conductor_temp_c: null, ice: false, wind: true,
               note: "maximum wind swing"}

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
           note: "edge conductor to building"}
      tree:
        - {check: vertical, min_distance_m: 7.0, source: V2,
           note: "to the tree's natural growth height"}
        - {check: wind_swing, min_distance_m: 7.0, source: V2}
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

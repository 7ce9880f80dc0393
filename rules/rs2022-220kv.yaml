# Profile: the 220 kV table of the published inspection system this project
# follows (buildings 6.0, trees 3.5, roads 8.0, rivers 7.0 m), over GB 50545.
#
# A profile names its base standard and replaces whole classes at the voltages
# it lists; what it does not list (here: the conductor-to-ground table) comes
# from the base. Its 3.5 m for trees is GB 50545's street-tree / urban-
# greenery value (a C value: only another project's configuration states
# it); the general tree rule of gb50545 is 4.5 m. Pick this profile to
# reproduce that system's judgements, gb50545 alone for the general rule.
# Warning margins are product choices, not the standard's.
format_version: 1
profile: rs2022-220kv
base: gb50545
title: "Published inspection system's 220 kV table (over GB 50545-2010)"
source: >-
  The published UAV inspection system's 220 kV clearance table; ground from
  GB 50545-2010; tags per docs/clearance-standards.md
condition: >-
  Vertical distances at maximum calculated sag (conductor at 40 °C, or iced
  with no wind), as in GB 50545-2010.
voltages:
  "220":
    warning_margin_m: 0.5
    # Only the four vertical checks of the published table (no wind swing).
    drop_classes: [street_tree, river_non_navigable]
    classes:
      building: {check: vertical, min_distance_m: 6.0, source: V2}
      # C value: the street-tree value, as the published system uses it.
      tree: {check: vertical, min_distance_m: 3.5, source: C,
             note: "street-tree / urban-greenery value, as the published system uses it (C value)"}
      road: {check: vertical, min_distance_m: 8.0, source: V2, note: "to the road surface"}
      # C value: navigable river, 5-year flood level.
      river: {check: vertical, min_distance_m: 7.0, source: C,
              note: "navigable river, to the 5-year flood level (C value)"}

"""``clearance sim``: synthetic dual-stereo flights with exact ground truth.

Thin wrapper over ``clearance_engine.fixtures.sim.write_flight``; the fixtures
(numpy/OpenCV renderer) are imported only when a command runs, so the core CLI
never pulls in cv2.
"""
from __future__ import annotations

import click

# Mirrors fixtures.world.SCENES / fixtures.sim.PROFILES (tests check they agree);
# spelled out here so `--help` works without importing the renderer.
SCENES = ("farmland", "village", "riverhill")
PROFILES = ("published", "survey")
CAMERA_EFFECTS = ("none", "ordinary", "random")
FAMILIES = ("default", "croprows-parallel", "croprows-oblique", "stubble", "bare-soil", "grass", "gravel",
            "paving", "plain-roofs", "water-glint", "low-sun", "bright-conductors", "overcast", "orthophoto")


@click.group("sim")
def command():
    """Synthetic corridor flights (recording-format v1 folders)."""


@command.command("flight")
@click.option("--scene", required=True, type=click.Choice(SCENES), help="Scene of the synthetic world.")
@click.option("--seed", default=0, show_default=True, type=int, help="Heights and placements vary with it.")
@click.option("--profile", default="published", show_default=True, type=click.Choice(PROFILES),
              help="published: the rig as published (blind band); survey: lower pair 45 deg down, UAV above.")
@click.option("--keyframes", default=6, show_default=True, type=click.IntRange(1, 500),
              help="Hover points ~4 m apart along the line.")
@click.option("--frames-per-keyframe", default=2, show_default=True, type=click.IntRange(1, 4),
              help="Frame sets recorded at each hover.")
@click.option("--scale", default=1.0, show_default=True, type=click.FloatRange(0.05, 1.0),
              help="Image scale of the 1280x960 cameras (intrinsics scale with it).")
@click.option("--masks/--no-masks", default=True, show_default=True,
              help="Also write groundtruth/masks and groundtruth/classes.")
@click.option("--upper-pitch-deg", type=float, help="Override the profile's upper pair pitch (+ up).")
@click.option("--upper-roll-deg", type=float, help="Override the upper pair's baseline roll.")
@click.option("--lower-pitch-deg", type=float, help="Override the lower pair pitch (- down).")
@click.option("--lower-roll-deg", type=float, help="Override the lower pair's baseline roll.")
@click.option("--camera-effects", type=click.Choice(CAMERA_EFFECTS), default="none", show_default=True,
              help="Camera effects on the renders: none (the renderer's look), ordinary (exposure, gamma, "
                   "defocus, 3 px motion blur, vignetting, noise, JPEG 70), random (drawn per stereo pair "
                   "and key frame from the seed, blur from the flight's motion); recorded in "
                   "groundtruth/camera_effects.csv.")
@click.option("--family", type=click.Choice(FAMILIES), default="default", show_default=True,
              help="Appearance family (ground, roofs, water, sun, sky, conductors); the geometry is the "
                   "scene's. Variants within a family come from --seed.")
@click.option("--survey-temp-c", type=click.FloatRange(-40.0, 120.0),
              help="Conductor temperature of the survey: the phase conductors are rendered at its sag, "
                   "conditions.yaml records it and groundtruth/design.csv holds the truth at 40 and 70 degC "
                   "(docs/ANALYSIS.md).")
@click.option("--years-later", type=click.FloatRange(0.0, 100.0), default=0.0, show_default=True,
              help="A later survey of the same world: the recording clock starts this many years "
                   "(365.25 days) later, and the trees have grown by --tree-growth-m.")
@click.option("--tree-growth-m", type=click.FloatRange(0.0, 20.0),
              help="Every tree's top is this much higher than in the scene (default: --years-later x the "
                   "rule table's tree growth rate, 0.3 m/year); groundtruth/growth.yaml records it.")
@click.option("--side-object", type=click.Choice(("building", "tall_tree", "none")),
              help="A side pass over the farmland world cleared of its objects, with this one beside the "
                   "far circuit (fixtures/side_scene.py): survey rig, lower pair at -35 deg unless given, "
                   "the general GB 50545 table. For wind swing and fall-in.")
@click.option("--force", is_flag=True, help="Write into a non-empty output folder.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Flight folder to write.")
def flight(scene, seed, profile, force, out_dir, **opts):
    """Render and write one flight folder with ground truth."""
    from clearance_engine.fixtures.sim import FlightLook, rig_spec, write_flight

    angles = {k: opts.pop(k) for k in ("upper_pitch_deg", "upper_roll_deg", "lower_pitch_deg", "lower_roll_deg")}
    side_object = opts.pop("side_object")
    if side_object is not None:
        from clearance_engine.fixtures.side_scene import SIDE_PASS_LOWER_PITCH_DEG, side_pass_world
        if scene != "farmland" or profile != "survey" or opts["family"] != "default":
            raise click.UsageError("--side-object flies the farmland scene in the survey profile "
                                   "(--scene farmland --profile survey), in the default appearance")
        if angles["lower_pitch_deg"] is None:
            angles["lower_pitch_deg"] = SIDE_PASS_LOWER_PITCH_DEG
        if opts["survey_temp_c"] is None:
            raise click.UsageError("--side-object needs --survey-temp-c: the conductor type it writes "
                                   "sets the wind swing")
        opts["world"] = side_pass_world(seed, None if side_object == "none" else side_object)
    rig = rig_spec(profile, **angles)
    # FlightLook's fields, by the same names; the others are write_flight's keywords
    look = FlightLook(**{k: opts.pop(k) for k in ("masks", "camera_effects", "family", "survey_temp_c",
                                                  "years_later", "tree_growth_m")})
    res = write_flight(out_dir, scene, seed=seed, profile=profile, overwrite=force, rig=rig, look=look, **opts)
    w, h = res.rig.cameras[0].resolution
    click.echo(f"wrote {res.path}: scene {scene} seed {seed}, profile {profile}, {len(res.keyframes)} key frames, "
               f"{res.images_written} images {w}x{h} in {res.timings_s['total_s']:.1f} s")
    if res.world.violating:
        click.echo(f"violating (rs2022-220kv): {', '.join(res.world.violating)}")

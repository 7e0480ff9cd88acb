"""The fixed scene suites: TUNING (what the estimator's settings were chosen on) and HELD_OUT
(scenes never used for tuning, on which nothing may be tuned).

Everything here is plain data: no randomness runs at import, every random choice (simulator
noise, thinning, a shake path's Fourier modes) is drawn from the explicit `seed` of its scene
when `benchmarks/heldout.py` builds it. Adding a scene to HELD_OUT is fine; changing or removing
one, or tuning anything on HELD_OUT, makes its figures in-sample.

TUNING = Table 1's 9 scenes (`benchmarks/table1.py`: camera, astronaut, brick on circle, wave,
spiral; seed = the image's index 0..2) plus the 18 further scenes of the 27-scene set the
trajectory refit was tuned on (the refit's calibration record, `docs/calibration.md`: coffee,
chelsea, gravel on circle, wave, spiral, line with seeds 10..12; six "shake" paths on camera,
coffee, chelsea, astronaut, brick, gravel, per axis a drift plus three sinusoids of 0.2 to 0.8
cycles per exposure, 22 to 46 px, simulator seeds 20..25 with path seeds 100..105). All
320x240, 40 ms, band-limited camera with 0.5 px optics, C = 0.2. The shake scenes were made by
one-off scripts that are not in the repository: they are re-specified here from that
description, so their draws are not the original ones.

HELD_OUT images avoid every image the estimator was tuned on (camera, astronaut, brick, coffee,
chelsea (scikit-image's `cat` too: the same picture), gravel), seeds are 200 and up, and the classes are the out-of-sample ones a new user
meets: other paths (random smooth shake at 0.2 to 2 cycles per exposure with
velocity reversals, line, spiral, circle, wave), DAVIS346 (346x260) and 320x240 sensors, sparse
frames (50 k to 150 k events, threshold mismatch 0.05 to 0.15, background activity), long
exposures (100 ms, 20 px), dense fine texture, and events from an independent pixel model
(`eventcv.simulate`, its default noise) for several scenes.

TUNING_SHAKE, TUNING_EVENTCV and TUNING_EDGES are tuning sets too (the joint route's keep rule
was chosen on them): violent shake and eventcv's band-limited pixel on the tuning images, and
violent shake of sharp-edged images that no other suite uses; their seeds are 40 and up, apart
from both suites'.
"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class Shake:
    """A random smooth path: per axis a drift plus `modes` sinusoids with frequencies drawn in
    `cycles` (cycles per exposure) and random phases and amplitudes, scaled to `blur_length` px
    of path over the exposure. Drawn from `seed` when the scene is built."""

    seed: int
    cycles: tuple[float, float] = (0.2, 2.0)
    modes: int = 3
    drift: float = 0.3  # drift's share of the path, per axis (small: the velocity reverses)


@dataclasses.dataclass(frozen=True)
class Scene:
    """One simulated exposure, fully specified.

    Attributes:
        name: unique, `image/path[/variant]`.
        image: scikit-image sample name (converted to grey).
        path: built-in pattern ("circle", "wave", "spiral", "line") or a `Shake`.
        seed: the simulator's seed (noise, thresholds, thinning).
        sensor_size: `(width, height)` px.
        blur_length: path length over the exposure, px.
        exposure: s.
        contrast_threshold: `C` (log intensity), both polarities.
        threshold_sigma: per-pixel threshold mismatch (relative).
        background_rate: background activity, Hz per pixel.
        events: thin the exposure's events (uniform, seeded) to about this many; 0 keeps all.
        simulator: "jaxdeblur" (its ESIM events) or "eventcv" (`eventcv.simulate` on the same
            sub-frames, its default pixel model and noise; ground truth from jaxdeblur's frames).
    """

    name: str
    image: str
    path: str | Shake
    seed: int
    sensor_size: tuple[int, int] = (320, 240)
    blur_length: float = 40.0
    exposure: float = 0.04
    contrast_threshold: float = 0.2
    threshold_sigma: float = 0.0
    background_rate: float = 0.0
    events: int = 0
    simulator: str = "jaxdeblur"


def _table1() -> tuple[Scene, ...]:
    return tuple(Scene(f"{image}/{path}", image, path, seed=k)
                 for path in ("circle", "wave", "spiral")
                 for k, image in enumerate(("camera", "astronaut", "brick")))


def _refit_set() -> tuple[Scene, ...]:
    others = tuple(Scene(f"{image}/{path}", image, path, seed=10 + k)
                   for path in ("circle", "wave", "spiral", "line")
                   for k, image in enumerate(("coffee", "chelsea", "gravel")))
    shake = tuple(Scene(f"{image}/shake", image, Shake(seed=100 + k, cycles=(0.2, 0.8)), seed=20 + k,
                        blur_length=(22.0, 30.0, 34.0, 38.0, 42.0, 46.0)[k])
                  for k, image in enumerate(("camera", "coffee", "chelsea", "astronaut", "brick", "gravel")))
    return others + shake


TUNING: tuple[Scene, ...] = _table1() + _refit_set()

DAVIS = (346, 260)

HELD_OUT: tuple[Scene, ...] = (
    # other images, other seeds, the built-in paths, 320x240
    Scene("rocket/line", "rocket", "line", seed=200),
    Scene("rocket/spiral", "rocket", "spiral", seed=201),
    Scene("grass/circle", "grass", "circle", seed=202),
    Scene("coins/line", "coins", "line", seed=203),
    Scene("coins/spiral", "coins", "spiral", seed=204),
    Scene("moon/circle", "moon", "circle", seed=205, contrast_threshold=0.1),
    Scene("page/wave", "page", "wave", seed=206),
    Scene("cell/spiral", "cell", "spiral", seed=207),
    Scene("immunohistochemistry/circle", "immunohistochemistry", "circle", seed=208),
    Scene("clock/line", "clock", "line", seed=209, contrast_threshold=0.1),
    # random smooth shake, 0.2 to 2 cycles per exposure, velocity reversals
    Scene("grass/shake", "grass", Shake(seed=300), seed=210, blur_length=30.0),
    Scene("rocket/shake", "rocket", Shake(seed=301), seed=211, blur_length=40.0),
    Scene("coins/shake", "coins", Shake(seed=302), seed=212, blur_length=25.0),
    Scene("page/shake", "page", Shake(seed=303, cycles=(1.0, 2.0)), seed=213, blur_length=35.0),
    Scene("text/shake", "text", Shake(seed=304), seed=214, blur_length=30.0),
    Scene("logo/shake", "logo", Shake(seed=305, cycles=(0.5, 2.0)), seed=215, blur_length=45.0),
    # DAVIS346 size
    Scene("rocket/circle/davis", "rocket", "circle", seed=216, sensor_size=DAVIS),
    Scene("grass/spiral/davis", "grass", "spiral", seed=217, sensor_size=DAVIS),
    Scene("immunohistochemistry/line/davis", "immunohistochemistry", "line", seed=218, sensor_size=DAVIS),
    # sparse, real-like: 50 k to 150 k events, threshold mismatch, background activity
    Scene("hubble_deep_field/spiral/sparse", "hubble_deep_field", "spiral", seed=219, sensor_size=DAVIS, threshold_sigma=0.1,
          background_rate=0.5, events=100_000),
    Scene("coins/circle/sparse", "coins", "circle", seed=220, sensor_size=DAVIS, threshold_sigma=0.05,
          background_rate=0.2, events=50_000),
    Scene("rocket/wave/sparse", "rocket", "wave", seed=221, sensor_size=DAVIS, threshold_sigma=0.15,
          background_rate=1.0, events=150_000),
    Scene("grass/shake/sparse", "grass", Shake(seed=306), seed=222, sensor_size=DAVIS, blur_length=30.0,
          threshold_sigma=0.1, background_rate=0.5, events=80_000),
    # long exposures: 100 ms, about 20 px
    Scene("moon/shake/long", "moon", Shake(seed=307, cycles=(0.2, 1.0)), seed=223, sensor_size=DAVIS,
          blur_length=20.0, exposure=0.1, contrast_threshold=0.1, threshold_sigma=0.1, background_rate=0.2),
    Scene("page/line/long", "page", "line", seed=224, blur_length=20.0, exposure=0.1),
    # dense fine texture; large structures with fine detail
    Scene("grass/circle/dense", "grass", "circle", seed=225, contrast_threshold=0.1),
    Scene("hubble_deep_field/spiral", "hubble_deep_field", "spiral", seed=226),
    # events from an independent pixel model (eventcv.simulate, default noise)
    Scene("grass/wave/eventcv", "grass", "wave", seed=227, simulator="eventcv"),
    Scene("coins/line/eventcv", "coins", "line", seed=228, simulator="eventcv"),
    Scene("cell/spiral/eventcv", "cell", "spiral", seed=229, simulator="eventcv"),
    Scene("rocket/circle/eventcv", "rocket", "circle", seed=230, simulator="eventcv", sensor_size=DAVIS),
    Scene("page/shake/eventcv", "page", Shake(seed=308), seed=231, simulator="eventcv", blur_length=30.0),
)

# Events from eventcv's band-limited pixel on the TUNING images (seeds 40 and up, shake path
# seeds 120 and up): where a rule for the joint route's band-limited pixels is chosen, so that
# HELD_OUT's eventcv scenes stay out of sample.
TUNING_EVENTCV: tuple[Scene, ...] = (
    Scene("camera/circle/eventcv", "camera", "circle", seed=40, simulator="eventcv"),
    Scene("astronaut/spiral/eventcv", "astronaut", "spiral", seed=41, simulator="eventcv"),
    Scene("brick/wave/eventcv", "brick", "wave", seed=42, simulator="eventcv"),
    Scene("coffee/line/eventcv", "coffee", "line", seed=43, simulator="eventcv", sensor_size=DAVIS),
    Scene("gravel/spiral/eventcv", "gravel", "spiral", seed=44, simulator="eventcv", sensor_size=DAVIS),
    Scene("camera/shake/eventcv", "camera", Shake(seed=120), seed=45, simulator="eventcv", blur_length=30.0),
    Scene("chelsea/shake/eventcv", "chelsea", Shake(seed=121), seed=46, simulator="eventcv", blur_length=35.0),
    Scene("astronaut/shake/eventcv", "astronaut", Shake(seed=122, cycles=(1.0, 2.0)), seed=47,
          simulator="eventcv", blur_length=30.0),
)

# Violent shake (0.2 to 2 cycles per exposure, as HELD_OUT's) on the TUNING images, seeds 50 and
# up, path seeds 130 and up: the per-window route's failures, where the joint route must win.
TUNING_SHAKE: tuple[Scene, ...] = tuple(
    Scene(f"{image}/shake2", image, Shake(seed=130 + k, cycles=((0.2, 2.0), (1.0, 2.0))[k % 2]), seed=50 + k,
          blur_length=(25.0, 30.0, 35.0, 40.0, 45.0, 30.0)[k])
    for k, image in enumerate(("camera", "coffee", "chelsea", "astronaut", "brick", "gravel")))

# Violent shake of high-contrast, sharp-edged images that no suite uses (binary shapes, a
# checkerboard, a phantom), seeds 60 and up, path seeds 140 and up: ideal pixels whose edges
# fire long runs of events, for the joint route's lag-corrected check.
TUNING_EDGES: tuple[Scene, ...] = tuple(
    Scene(f"{image}/shake2", image, Shake(seed=140 + k, cycles=((0.2, 2.0), (1.0, 2.0))[k % 2]), seed=60 + k,
          blur_length=(30.0, 40.0, 25.0, 35.0)[k])
    for k, image in enumerate(("horse", "checkerboard", "shepp_logan_phantom", "binary_blobs")))

SUITES = {"tuning": TUNING, "held_out": HELD_OUT, "tuning_eventcv": TUNING_EVENTCV,
          "tuning_shake": TUNING_SHAKE, "tuning_edges": TUNING_EDGES}


@dataclasses.dataclass(frozen=True)
class RotationScene:
    """One exposure of a turning camera (`jaxdeblur._simulate_rotation.simulate_rotation`).

    Attributes:
        name: unique, `image/path/variant`.
        image: scikit-image sample name.
        path: "shake" (smooth random, three modes of 0.2 to 2 cycles per exposure per axis) or
            "linear" (constant angular velocity).
        rotation_deg: range over the exposure of (pitch, yaw, roll), degrees.
        seed: the simulator's seed (the path and every noise source).
        sensor_size: `(width, height)` px.
        focal_error: the estimator is given `fx, fy` times `1 + focal_error` (a wrong
            calibration); 0 = the true intrinsics.
        threshold_sigma, background_rate, frame_noise: as `simulate_rotation`.
    """

    name: str
    image: str
    path: str
    rotation_deg: tuple[float, float, float]
    seed: int
    sensor_size: tuple[int, int] = DAVIS
    focal_error: float = 0.0
    threshold_sigma: float = 0.0
    background_rate: float = 0.0
    frame_noise: float = 0.0


# Rotational shake (issue: roll up to 3 degrees, yaw and pitch up to 2 degrees over the
# exposure; 346x260 and 640x480). Tuning images are the estimator's tuning images; held-out
# images and seeds are disjoint from them, as for HELD_OUT.
VGA = (640, 480)
ROTATION_TUNING: tuple[RotationScene, ...] = (
    RotationScene("camera/shake", "camera", "shake", (1.0, 1.0, 3.0), seed=1),
    RotationScene("brick/shake", "brick", "shake", (2.0, 1.0, 2.0), seed=2),
    RotationScene("gravel/linear", "gravel", "linear", (0.5, 0.5, 3.0), seed=3),
    RotationScene("coffee/shake", "coffee", "shake", (1.5, 2.0, 1.0), seed=4),
    RotationScene("astronaut/linear", "astronaut", "linear", (1.0, 2.0, 2.0), seed=5),
    RotationScene("chelsea/shake/vga", "chelsea", "shake", (1.0, 1.5, 2.5), seed=6, sensor_size=VGA),
)
ROTATION_HELD_OUT: tuple[RotationScene, ...] = (
    RotationScene("rocket/shake", "rocket", "shake", (1.0, 1.5, 3.0), seed=401),
    RotationScene("grass/shake", "grass", "shake", (2.0, 2.0, 2.0), seed=402),
    RotationScene("coins/linear", "coins", "linear", (0.5, 1.0, 3.0), seed=403),
    RotationScene("page/shake", "page", "shake", (1.5, 1.0, 2.5), seed=404),
    RotationScene("clock/linear", "clock", "linear", (1.0, 0.5, 2.0), seed=405),
    RotationScene("hubble_deep_field/shake", "hubble_deep_field", "shake", (2.0, 1.0, 3.0), seed=406),
    RotationScene("rocket/shake/vga", "rocket", "shake", (1.0, 2.0, 3.0), seed=407, sensor_size=VGA),
    RotationScene("grass/linear/vga", "grass", "linear", (2.0, 1.0, 2.0), seed=408, sensor_size=VGA),
    RotationScene("coins/shake/noisy", "coins", "shake", (1.5, 1.5, 3.0), seed=409,
                  threshold_sigma=0.1, background_rate=1.0, frame_noise=0.01),
    RotationScene("rocket/shake/focal+20", "rocket", "shake", (1.0, 1.5, 3.0), seed=401, focal_error=0.2),
    RotationScene("rocket/shake/focal-20", "rocket", "shake", (1.0, 1.5, 3.0), seed=401, focal_error=-0.2),
)
# Uniform (translating) scenes `auto` must leave on the translation route.
ROTATION_UNIFORM = {
    "tuning": ("camera/circle", "brick/wave", "gravel/spiral"),
    "held_out": ("rocket/line", "coins/shake", "page/wave", "rocket/circle/davis"),
}
ROTATION_SUITES = {"tuning": ROTATION_TUNING, "held_out": ROTATION_HELD_OUT}

# The few scenes `--quick` runs (one per simulator, one shake, one sparse), by name.
QUICK = {"tuning": ("camera/circle",),
         "held_out": ("coins/line", "coins/shake", "coins/circle/sparse", "coins/line/eventcv"),
         "tuning_shake": ("coffee/shake2",), "tuning_eventcv": ("coffee/line/eventcv",),
         "tuning_edges": ("horse/shake2",)}


def _check() -> None:
    """The suites' invariants (run by `benchmarks/heldout.py`)."""
    tuned = {s.image for s in TUNING} | {"cat"}  # scikit-image's cat is chelsea
    assert not tuned & {s.image for s in HELD_OUT}, "a held-out scene uses a tuning image"
    assert len({s.name for s in HELD_OUT}) == len(HELD_OUT) >= 30
    assert len({s.name for s in TUNING}) == len(TUNING) == 27
    extra = TUNING_EVENTCV + TUNING_SHAKE + TUNING_EDGES
    assert {s.image for s in TUNING_EVENTCV + TUNING_SHAKE} <= tuned
    assert not {s.image for s in TUNING_EDGES} & ({s.image for s in HELD_OUT} | tuned)
    assert len({s.name for s in extra}) == len(extra)
    assert not {s.seed for s in extra} & {s.seed for s in TUNING + HELD_OUT}

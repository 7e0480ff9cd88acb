"""The `jaxdeblur` command line.

Exit codes (docs/contract.md#7-exit-codes): 0 success; 2 bad input or usage, one line on stderr naming the file
and the problem; 1 internal error (set JAXDEBLUR_DEBUG=1 to see its traceback). Heavy imports (JAX) happen inside the subcommand handlers so
that `--help` is instant.
"""

import argparse
import math
import os
import pathlib
import sys
from collections.abc import Callable, Sequence

from ._errors import InputError, NotAvailableError
from ._status import FrameStatus

PATTERNS = ("circle", "wave", "spiral", "line")
DECONV_METHODS = ("cho", "wiener", "hyperlaplacian", "rl")
TIME_UNITS = ("s", "ms", "us", "ns")
MOTIONS = ("translation", "rotation", "affine", "auto")  # _select.MOTIONS (kept light: no JAX import)
LAG_MODES = ("off", "correct")  # _lag.LAG_MODES
DEFAULT_FOV_DEG = 70.0  # _simulate_rotation.DEFAULT_FOV_DEG


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on usage errors already; make its message one line like ours."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _add_event_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--events", metavar="EV", help="event file (.txt/.csv ECD, .npz, .h5/.hdf5, .aedat4)")
    p.add_argument("--format", choices=("txt", "csv", "npz", "h5", "hdf5", "aedat4"),
                   help="event file format when the extension does not tell")
    p.add_argument("--exposure", nargs=2, type=float, metavar=("T0", "T1"),
                   help="exposure begin and end, in the unit the event file stores its timestamps "
                        "(s for ECD text, us for DSEC HDF5 and AEDAT4) unless --time-unit says")
    p.add_argument("--time-unit", choices=TIME_UNITS,
                   help="unit of the event file's timestamps and of --exposure (overrides the format's)")
    p.add_argument("--windows", type=int, metavar="N", help="number of velocity windows N in the exposure")
    p.add_argument("--trajectory", choices=("paper", "joint"), default="paper",
                   help="paper: per-window velocities, quadratic fit, eq. 5 (default); joint: that "
                        "trajectory refined as one B-spline fitted to all the exposure's events")
    p.add_argument("--pixel-lag", choices=LAG_MODES, default="off",
                   help="the photoreceptor's lag in the event times: off (as recorded, default) or correct "
                        "(each pixel's run of events moved to the run's first event: for band-limited pixels "
                        "only, it harms ideal ones)")
    p.add_argument("--motion", choices=MOTIONS, default="translation",
                   help="motion model: translation (one kernel, default), rotation (the camera turning: "
                        "a kernel per region, deconvolved patch-wise), affine (a first-order image-plane "
                        "field), auto (rotation only where it fits clearly better and the blur varies)")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"),
                   help="event camera intrinsics, px, for --motion rotation/auto (default: a "
                        f"{DEFAULT_FOV_DEG:g} degree horizontal field of view, centred; a warning says so)")
    p.add_argument("--calibration", metavar="FILE",
                   help="instead of --intrinsics: a DV calibration file (.json or .xml; its only camera "
                        "or the rig's master; needs dv-processing), for --motion rotation/auto")
    p.add_argument("--field-out", metavar="F.npz",
                   help="with --motion rotation/affine/auto: write the kernel field (kernels, region "
                        "centres, sensor size; KernelField.load reads it; deconvolve --kernel takes it)")
    p.add_argument("--sensor-size", type=int, nargs=2, metavar=("W", "H"),
                   help="event sensor size, px, for files that store none (default: the file's; else, "
                        "for deblur, the frame's when every event fits inside it; else the largest "
                        "event coordinates + 1)")


def _deconv_method(args: argparse.Namespace):
    """The deconvolution method object of `--deconv` (`Cho()` for "cho", ...), with
    `--edge-prior` where the command has it."""
    from ._deconv import METHODS, Cho

    beta = getattr(args, "edge_prior", None)
    if beta is None:
        return METHODS[args.deconv]()
    if args.deconv != "cho":
        raise InputError(f"--edge-prior is Cho's event edge prior; it does not go with --deconv {args.deconv}")
    if not (math.isfinite(beta) and beta >= 0):
        raise InputError(f"--edge-prior must be a finite strength >= 0, got {beta}")
    return Cho(edge_prior=beta)


def _uncertainty_options(args: argparse.Namespace) -> dict:
    """`DeblurConfig`'s `kernel_uncertainty` and `length_uncertainty` from the flags."""
    f = args.length_uncertainty
    if not (math.isfinite(f) and f >= 0):
        raise InputError(f"--length-uncertainty must be a finite fraction >= 0, got {f}")
    if (args.kernel_uncertainty != "off" or f > 0) and args.deconv != "cho":
        raise InputError(f"--kernel-uncertainty and --length-uncertainty enter Cho's data term; "
                         f"they do not go with --deconv {args.deconv}")
    return {"kernel_uncertainty": args.kernel_uncertainty, "length_uncertainty": f}


def _add_deconv_option(p: argparse.ArgumentParser, *, edge_prior: bool = False) -> None:
    p.add_argument("--deconv", choices=DECONV_METHODS, default="cho",
                   help="non-blind deconvolution method (default: cho, Cho et al. 2011)")
    if edge_prior:
        p.add_argument("--column-noise", choices=("off", "remove"), default="off",
                       help="remove the frame's column offsets (APS column fixed-pattern noise) before "
                            "deconvolution (default off)")
        p.add_argument("--edge-prior", type=float, metavar="BETA",
                       help="Cho with the event edge prior of strength BETA (prior weights times "
                            "(1+BETA)^(1-2E), E the events' edge map; one-kernel frames; default off)")
        p.add_argument("--kernel-uncertainty", choices=("off", "events"), default="off",
                       help="events: read the kernel's error off two halves of the sensor (four more "
                            "kernel solves) and deconvolve with the resulting draws of the kernel, "
                            "their expected misfit (Cho; one-kernel frames; default off)")
        p.add_argument("--length-uncertainty", type=float, default=0.0, metavar="FRAC",
                       help="a prior relative error FRAC of the kernel trajectory's length, added to "
                            "those draws (Cho; e.g. 0.1 against ghost edges; default 0 = none)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxdeblur", description="Event-based motion deblurring.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    p = sub.add_parser("demo", help="end to end on a built-in synthetic scene (no files needed)")
    p.add_argument("--pattern", choices=PATTERNS[:3], default="circle", help="camera path (default circle)")
    p.add_argument("--out-dir", default="demo_out", metavar="DIR", help="where to write (default demo_out)")
    p.set_defaults(handler=_cmd_demo)

    p = sub.add_parser("deblur", help="deblur a frame (or every frame of recordings) from its events")
    _add_event_options(p)
    p.add_argument("--frame", metavar="FRAME", help="blurred frame (PNG/TIFF 8/16-bit, .npy float)")
    p.add_argument("--out", metavar="OUT", help="deblurred frame (keeps the input's bit depth unless .npy)")
    p.add_argument("--kernel-out", metavar="K.npy", help="also write the estimated kernel")
    p.add_argument("--report", metavar="R.json", help="JSON report: parameters, velocities, result codes, timings")
    p.add_argument("--figure", metavar="F.png", help="a diagnostic figure")
    _add_deconv_option(p, edge_prior=True)
    p.add_argument("--method", choices=("ours", "edi"), default="ours", help="ours (kernel + deconvolution) or EDI")
    p.add_argument("--frame-scale", type=float, default=1.0, metavar="S", help="frame pixels per event pixel")
    p.add_argument("--time-offset", type=float, default=0.0, metavar="DT",
                   help="frame clock minus event clock, in the exposure's unit")
    p.add_argument("--recording", metavar="REC",
                   help="deblur every frame of a recording (.aedat4, or an HDF5 recording: .h5/.hdf5)")
    p.add_argument("--frames", metavar="DIR",
                   help="with --recording events.raw: frame images (sorted by name) of a separate camera "
                        "whose exposures are the trigger edges on --trigger-channel")
    p.add_argument("--trigger-channel", type=int, metavar="C",
                   help="with --frames: trigger channel whose rising edge begins and falling edge ends an exposure")
    p.add_argument("--invert-triggers", action="store_true",
                   help="with --frames: falling edge begins, rising edge ends an exposure")
    p.add_argument("--devices", type=int, metavar="N",
                   help="with --recording: shard batches of frames over N devices (default: all JAX "
                        "devices; on a CPU-only machine N host devices are made, sharing its cores)")
    p.add_argument("--batch", type=int, metavar="B",
                   help="with --recording: deblur B frames at a time in one batched program, sharded "
                        "over the devices (default: one per device; one device: frame by frame)")
    p.add_argument("--recordings", metavar="GLOB", help="many recordings on a Dask cluster")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address (default: a local cluster)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="worker processes of the local cluster with --recordings (default 2)")
    p.add_argument("--chunk-frames", type=int, metavar="M",
                   help="with --recordings: one task per M frames of a long recording (default: per recording)")
    p.add_argument("--out-dir", metavar="DIR", help="output folder for --recording/--recordings")
    p.add_argument("--fuse", type=int, default=0, metavar="K", help="fuse K restored neighbours on each side")
    p.set_defaults(handler=_cmd_deblur)

    p = sub.add_parser("kernel", help="estimate the blur kernel of an exposure from its events")
    _add_event_options(p)
    p.add_argument("--out", metavar="K.npy", help="kernel (.npy float32, sums to 1)")
    p.add_argument("--report", metavar="R.json", help="JSON report: velocities, window times, result codes")
    p.set_defaults(handler=_cmd_kernel)

    p = sub.add_parser("deconvolve", help="non-blind deconvolution of a frame with a given kernel")
    p.add_argument("--frame", metavar="FRAME", required=True)
    p.add_argument("--kernel", metavar="K.npy", required=True,
                   help="a kernel (.npy), or a kernel field (.npz, as kernel/deblur --field-out write)")
    p.add_argument("--out", metavar="OUT", required=True)
    _add_deconv_option(p)
    p.set_defaults(handler=_cmd_deconvolve)

    p = sub.add_parser("simulate", help="synthetic blurred frame, sharp frame, kernel and events")
    p.add_argument("--image", metavar="SRC", required=True,
                   help="source image file, or a scikit-image sample name (e.g. camera, astronaut)")
    p.add_argument("--pattern", choices=PATTERNS, default="circle")
    p.add_argument("--out-dir", metavar="DIR", required=True)
    p.add_argument("--blur-length", type=float, default=40.0, metavar="PX", help="path length over the exposure, px")
    p.add_argument("--exposure", type=float, default=0.04, metavar="S", help="exposure time, s")
    p.add_argument("--threshold", type=float, default=0.2, metavar="C", help="contrast threshold C+ = C-")
    p.add_argument("--sensor-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"))
    p.add_argument("--noise", action="store_true",
                   help="realistic sensor noise: threshold mismatch 0.03, 20 Hz background, 5 hot pixels")
    p.add_argument("--frame-noise", type=float, default=0.0, metavar="SIGMA", help="Gaussian noise on the blurred frame")
    p.add_argument("--aps-noise", action="store_true",
                   help="DAVIS-like APS noise on the blurred frame instead (jaxdeblur.ApsNoise(): shot, read, "
                        "pixel and column fixed pattern, 8 bits)")
    p.add_argument("--events-format", choices=("npz", "txt", "h5"), default="npz")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=_cmd_simulate)

    p = sub.add_parser("sweep", help="evaluate a grid of parameters over a dataset")
    p.add_argument("--config-grid", metavar="GRID.json", required=True,
                   help="parameter lists and dataset (format: python -c 'import jaxdeblur.sweep; "
                        "help(jaxdeblur.sweep)')")
    p.add_argument("--out-dir", metavar="DIR", required=True, help="where sweep.csv and sweep_summary.csv go")
    p.add_argument("--recordings", metavar="GLOB", help="recordings to sweep over (replaces the grid's dataset)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address (default: a local cluster)")
    p.add_argument("--workers", type=int, default=2, metavar="N", help="workers of the local cluster (default 2)")
    p.set_defaults(handler=_cmd_sweep)

    p = sub.add_parser("bench", help="accuracy and throughput of this machine on a simulated scene")
    p.add_argument("--events", type=int, nargs="+", default=[100_000, 250_000], metavar="N",
                   help="event counts per exposure to measure (default 100000 250000)")
    p.add_argument("--image", default="camera", help="scikit-image sample to simulate from (default camera)")
    p.add_argument("--pattern", choices=PATTERNS, default="spiral", help="camera path (default spiral)")
    p.add_argument("--sensor-size", type=int, nargs=2, default=(346, 260), metavar=("W", "H"),
                   help="px (default 346 260, a DAVIS346)")
    p.add_argument("--windows", type=int, default=8, metavar="N", help="velocity windows per exposure")
    _add_deconv_option(p)
    p.add_argument("--repeats", type=int, default=5, help="timed calls after the warm-up (median reported)")
    p.add_argument("--no-peers", action="store_true", help="skip eventcv even when it is installed")
    p.add_argument("--json", metavar="OUT.json", help="also write the figures as JSON")
    p.set_defaults(handler=_cmd_bench)
    return parser


def _require(args: argparse.Namespace, *names: str) -> None:
    missing = [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is None]
    if missing:
        raise InputError(f"jaxdeblur {args.command}: missing required option(s) {', '.join(missing)}")


def _not_available(what: str) -> NotAvailableError:
    return NotAvailableError(f"{what} is not available yet in this version of jaxdeblur")


DEMO_IMAGE = "astronaut"  # a scikit-image sample: faces, fabric and flat areas


def _cmd_demo(args: argparse.Namespace) -> int:
    import time

    from ._metrics import psnr, ssim
    from ._simulate import simulate, write_simulation
    from .figures import deblur_figure
    from .io import ImageInfo, write_image
    from .pipeline import DeblurConfig, deblur, report, write_json

    out = pathlib.Path(args.out_dir)
    start = time.perf_counter()
    print(f"simulating the built-in scene: scikit-image '{DEMO_IMAGE}', {args.pattern} path, 320x240, "
          "40 px of blur in a 40 ms exposure")
    sim = simulate(DEMO_IMAGE, args.pattern, seed=0)
    files = write_simulation(sim, out)
    t_sim = time.perf_counter() - start
    print(f"  {len(sim.events):,} events in {t_sim:.1f} s")
    result = deblur(sim.events, sim.blurred, sim.t_begin, sim.t_end)
    write_image(out / "deblurred.png", result.image, like=ImageInfo(16, 3 if result.image.ndim == 3 else 1))
    _write_npy(out / "kernel.npy", result.kernel)
    write_json(out / "report.json", report(result, t_begin=sim.t_begin, t_end=sim.t_end, config=DeblurConfig(),
                                           inputs={"demo": DEMO_IMAGE, "pattern": args.pattern}))
    deblur_figure(out / "figure.png", sim.blurred, result, sim.events)
    print(f"  PSNR / SSIM against the sharp frame: input {psnr(sim.sharp, sim.blurred):.2f} dB / "
          f"{ssim(sim.sharp, sim.blurred):.3f}, deblurred {psnr(sim.sharp, result.image):.2f} dB / "
          f"{ssim(sim.sharp, result.image):.3f}")
    stages = {"simulate": t_sim} | result.timings
    print("  time per stage (first call includes compilation): "
          + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))
    print(f"  wrote {out}/: deblurred.png, kernel.npy, report.json, figure.png, and the scene ("
          + ", ".join(pathlib.Path(f).name for f in files.values()) + ")")
    return 0


_UNIT_SECONDS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def _events_and_exposure(args: argparse.Namespace):
    """Read `--events` and convert `--exposure` (the file's time unit) to seconds."""
    from .io import read_events, stored_time_unit

    unit = args.time_unit or stored_time_unit(args.events, format=args.format)
    t0, t1 = (v * _UNIT_SECONDS[unit] for v in args.exposure)
    if not t1 > t0:
        raise InputError(f"--exposure: T1 = {args.exposure[1]} must be after T0 = {args.exposure[0]} ({unit})")
    t_range = None
    if pathlib.Path(args.events).suffix.lower() in (".h5", ".hdf5") or args.format in ("h5", "hdf5"):
        # read only the exposure (and a margin for windows that reach past its ends)
        t_range = (t0 - (t1 - t0), t1 + (t1 - t0))
    sensor_size = None if args.sensor_size is None else tuple(args.sensor_size)
    events = read_events(args.events, time_unit=args.time_unit, format=args.format, t_range=t_range,
                         sensor_size=sensor_size)
    return events, t0, t1, unit


def _kernel_config(args: argparse.Namespace):
    from ._estimate import KernelConfig

    options = dict(trajectory=getattr(args, "trajectory", "paper"), pixel_lag=getattr(args, "pixel_lag", "off"))
    if args.windows is None:
        return KernelConfig(**options)
    if args.windows < 1:
        raise InputError(f"--windows must be at least 1, got {args.windows}")
    return KernelConfig(n_windows=args.windows, **options)


def _motion_options(args: argparse.Namespace) -> dict:
    """`DeblurConfig`'s `motion` and `intrinsics` from `--motion`, `--intrinsics` and
    `--calibration`."""
    for flag, value in (("--intrinsics", args.intrinsics), ("--calibration", args.calibration)):
        if value is not None and args.motion not in ("rotation", "auto"):
            raise InputError(f"{flag} goes with --motion rotation or auto")
    if args.intrinsics is not None and args.calibration is not None:
        raise InputError("give the intrinsics once: --intrinsics or --calibration, not both")
    if args.field_out is not None and args.motion == "translation":
        raise InputError("--field-out needs --motion rotation, affine or auto (translation gives one kernel)")
    if args.calibration is not None:
        from ._calibration import read_calibration

        return {"motion": args.motion, "intrinsics": read_calibration(args.calibration)}
    if args.intrinsics is None:
        return {"motion": args.motion, "intrinsics": None}
    from ._select import check_intrinsics

    return {"motion": args.motion, "intrinsics": check_intrinsics(args.intrinsics)}


def _write_field(path, estimate) -> None:
    """Write the estimate's kernel field to `path` (`.npz`) if one is asked for; a note when the
    frame got one kernel."""
    if path is None:
        return
    field = None if estimate is None else estimate.field
    if field is None:
        print(f"no kernel field to write to {path}: the frame got one kernel (translation, or no motion)")
        return
    from .io import atomic_write

    with atomic_write(path) as tmp:
        with open(tmp, "wb") as f:
            field.save(f)


def _cmd_deblur(args: argparse.Namespace) -> int:
    from .pipeline import DeblurConfig, check_frame, deblur, deblur_recording, report, write_json

    if args.sensor_size is not None and (args.recording is not None or args.recordings is not None):
        raise InputError("--sensor-size applies to --events; a recording's sensor size comes from the file")
    if args.recordings is not None:
        return _deblur_recordings(args)
    if args.fuse < 0:
        raise InputError(f"--fuse must be 0 or more, got {args.fuse}")
    if args.fuse and args.recording is None:
        raise InputError("--fuse needs --recording (it fuses neighbouring frames of one recording)")
    if args.recording is None and (args.frames is not None or args.trigger_channel is not None):
        raise InputError("--frames and --trigger-channel need --recording EVENTS.raw")
    if args.recording is not None:
        _require(args, "out_dir")
        devices = _devices(args.devices)
        if args.batch is not None and args.batch < 1:
            raise InputError(f"--batch must be at least 1, got {args.batch}")
        # recordings (AEDAT4, HDF5) store microseconds: --time-offset is in that unit
        config = DeblurConfig(kernel=_kernel_config(args), deconv=_deconv_method(args),
                              method=args.method, frame_scale=args.frame_scale, time_offset=args.time_offset * 1e-6,
                              column_noise=args.column_noise, **_uncertainty_options(args),
                              **_motion_options(args))
        recording = args.recording
        if args.frames is not None or args.trigger_channel is not None:
            if args.frames is None or args.trigger_channel is None:
                raise InputError("--frames and --trigger-channel go together (frame files paired with trigger edges)")
            from .io import open_trigger_recording

            recording = open_trigger_recording(args.recording, args.frames, args.trigger_channel,
                                               invert=args.invert_triggers)
        entries = deblur_recording(recording, args.out_dir, config=config, fuse=args.fuse,
                                   devices=devices, batch_size=args.batch)
        counts: dict[str, int] = {}
        for e in entries:
            counts[e["status"]] = counts.get(e["status"], 0) + 1
        print(f"{len(entries)} frames written to {args.out_dir}/: "
              + ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in sorted(counts.items())))
        if counts.get(FrameStatus.NO_MOTION, 0) + counts.get(FrameStatus.TOO_FEW_EVENTS, 0) == len(entries):
            print("no measurable motion was found in any frame: outputs equal the inputs")
        return 0

    from ._events import Events
    from ._files import inferred_size_note, sensor_for_frame
    from .io import read_image, stored_sensor_size, write_image

    _require(args, "events", "frame", "exposure", "out")
    events, t0, t1, unit = _events_and_exposure(args)
    frame, info = read_image(args.frame)
    offset = args.time_offset * _UNIT_SECONDS[unit]
    config = DeblurConfig(kernel=_kernel_config(args), deconv=_deconv_method(args),
                          method=args.method, frame_scale=args.frame_scale, time_offset=offset,
                          column_noise=args.column_noise, **_uncertainty_options(args),
                          **_motion_options(args))
    sensor_note = None
    stated = args.sensor_size is not None or stored_sensor_size(args.events, format=args.format) is not None
    if not stated:
        sensor_note = inferred_size_note(args.events, events)
        size = sensor_for_frame(events, frame.shape[:2], args.frame_scale)
        if size is not None and size != events.sensor_size:
            events = Events(events.x, events.y, events.t, events.p, size, source=args.events)
            print(f"jaxdeblur deblur: {sensor_note}; using the frame's {size[0]}x{size[1]} "
                  f"(every event fits inside it; --sensor-size W H to override)", file=sys.stderr)
    try:
        check_frame(frame, events, args.frame_scale, sensor_note=sensor_note, sensor_stated=stated)
    except InputError as err:
        raise InputError(f"{args.frame}: {err}") from err
    try:
        result = deblur(events, frame, t0, t1, config=config)
    except InputError as err:
        raise InputError(f"{args.events}: {err}") from err
    write_image(args.out, result.image, like=info)
    if args.kernel_out is not None and result.kernel is not None:
        _write_npy(args.kernel_out, result.kernel)
    _write_field(args.field_out, result.kernel_estimate)
    if args.report is not None:
        inputs = {"events": args.events, "frame": args.frame, "exposure": list(args.exposure), "time_unit": unit}
        write_json(args.report, report(result, t_begin=t0, t_end=t1, config=config, inputs=inputs))
    if args.figure is not None:
        from .figures import deblur_figure

        deblur_figure(args.figure, frame, result, events)
    if result.status == FrameStatus.NO_MOTION:
        print("no measurable motion in the exposure: the frame was written unchanged")
    score = result.edge_agreement
    if score is not None and score["output"] < score["input"]:
        print(f"warning: the restored frame's edges agree less with the events than the input's "
              f"(edge agreement {score['output']:.3f} < {score['input']:.3f}): the kernel may be wrong")
    print(f"wrote {args.out} ({result.status}; " + ", ".join(f"{k} {v:.3f} s" for k, v in result.timings.items()) + ")")
    return 0


def _devices(n: int | None):
    """The first `n` JAX devices (None: all). A CPU-only machine gets `n` host devices, made
    before JAX starts its backend (importing jaxdeblur runs no JAX operation)."""
    import jax

    if n is None:
        return None
    if n < 1:
        raise InputError(f"--devices must be at least 1, got {n}")
    try:  # only the CPU backend reads it; harmless where there are accelerators
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend has started already (not from the command line)
        pass
    devices = jax.devices()
    if len(devices) < n:
        raise InputError(f"--devices {n}: only {len(devices)} {devices[0].platform} device(s) are available")
    return devices[:n]


def _deblur_recordings(args: argparse.Namespace) -> int:
    """`deblur --recordings GLOB`: exit 0 when every unit worked; 1 when some failed (their
    errors are in results.csv and on stderr, the others' outputs are written): a partial
    result is not a success a script should miss; 2 for bad input (no match, bad options)."""
    from . import cluster
    from .pipeline import DeblurConfig

    _require(args, "out_dir")
    if args.recording is not None:
        raise InputError("give either --recording or --recordings, not both")
    if args.fuse < 0:
        raise InputError(f"--fuse must be 0 or more, got {args.fuse}")
    if args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    if args.chunk_frames is not None and args.chunk_frames < 1:
        raise InputError(f"--chunk-frames must be at least 1, got {args.chunk_frames}")
    # as for --recording: AEDAT4 stores microseconds, --time-offset is in that unit
    config = DeblurConfig(kernel=_kernel_config(args), deconv=_deconv_method(args),
                          method=args.method, frame_scale=args.frame_scale, time_offset=args.time_offset * 1e-6,
                          column_noise=args.column_noise, **_uncertainty_options(args),
                          **_motion_options(args))
    path = cluster.deblur_recordings(args.recordings, args.out_dir, config=config, scheduler=args.scheduler,
                                     n_workers=args.workers, chunk_frames=args.chunk_frames, fuse=args.fuse)
    run = cluster.last_run
    print(f"{run.n_frames} frames of {run.n_units} units in {run.seconds:.1f} s; results in {path}")
    if run.failed:
        for recording, unit, error in run.failed:
            print(f"jaxdeblur deblur: {recording} ({unit}) failed: {error}", file=sys.stderr)
        print(f"jaxdeblur deblur: {len(run.failed)} of {run.n_units} units failed (listed in {path})",
              file=sys.stderr)
        return 1
    return 0


def _write_npy(path: str, array) -> None:
    import numpy as np

    from .io import atomic_write

    with atomic_write(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, np.asarray(array, np.float32))


def _cmd_kernel(args: argparse.Namespace) -> int:
    from ._select import estimate_with_motion
    from .pipeline import versions, write_json

    _require(args, "events", "exposure", "out")
    events, t0, t1, unit = _events_and_exposure(args)
    motion = _motion_options(args)
    try:
        est, selection = estimate_with_motion(events, t0, t1, config=_kernel_config(args), **motion)
    except InputError as err:
        raise InputError(f"{args.events}: {err}") from err
    _write_npy(args.out, est.kernel)
    _write_field(args.field_out, est)
    if args.report is not None:
        rep = est.to_report() | {"inputs": {"events": args.events, "exposure": list(args.exposure),
                                            "time_unit": unit}, "versions": versions()}
        if selection is not None:
            rep["motion_selection"] = selection.to_report()
        write_json(args.report, rep)
    if not est.motion:
        print("no measurable motion in the exposure: the kernel is a delta")
    print(f"wrote {args.out} ({est.kernel.shape[0]}x{est.kernel.shape[1]} kernel, "
          f"{sum(n == 'successful' for n in est.result_names)}/{len(est.result_names)} windows solved)")
    return 0


def _cmd_deconvolve(args: argparse.Namespace) -> int:
    import numpy as np

    from ._deconv import deconvolve
    from .io import read_image, write_image

    frame, info = read_image(args.frame)
    method = _deconv_method(args)
    if args.kernel.endswith(".npz"):  # a kernel field (`--field-out`)
        from ._deconv._field import deconvolve_field
        from ._field import KernelField

        if not pathlib.Path(args.kernel).is_file():
            raise InputError(f"{args.kernel}: no such file")
        field = KernelField.load(args.kernel)
        run, note = (lambda: deconvolve_field(frame, field, method=method),
                     f" (kernel field, {field.grid[0]}x{field.grid[1]} regions)")
    else:
        try:
            kernel = np.load(args.kernel, allow_pickle=False)
        except FileNotFoundError:
            raise InputError(f"{args.kernel}: no such file") from None
        except (OSError, ValueError) as err:
            raise InputError(f"{args.kernel}: cannot read as a .npy kernel ({_one_line(err)})") from None
        run, note = (lambda: deconvolve(frame, kernel, method=method)), ""
    try:
        image = run()
    except InputError as err:
        raise InputError(f"{args.kernel}: {err}") from err
    write_image(args.out, np.asarray(image), like=info)
    print(f"wrote {args.out}{note}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ._aps import ApsNoise
    from ._simulate import simulate, write_simulation
    from .io import read_image

    if args.aps_noise and args.frame_noise:
        raise InputError("--aps-noise and --frame-noise: choose one")
    # a file if there is one, else a scikit-image sample name (simulate() checks the name)
    source = read_image(args.image)[0] if pathlib.Path(args.image).exists() else args.image
    noise = dict(threshold_sigma=0.03, background_rate=20.0, hot_pixels=5) if args.noise else {}
    sim = simulate(source, args.pattern, sensor_size=tuple(args.sensor_size), exposure=args.exposure,
                   blur_length=args.blur_length, contrast_threshold=args.threshold,
                   frame_noise=ApsNoise() if args.aps_noise else args.frame_noise, seed=args.seed, **noise)
    files = write_simulation(sim, args.out_dir, events_format=args.events_format)
    print(f"{len(sim.events):,} events, exposure [{sim.t_begin}, {sim.t_end}] s; wrote "
          + ", ".join(files.values()))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    """Exit 0 when every task worked, 1 when some failed (listed in sweep.csv and on stderr),
    2 for a bad grid (one line naming the file and the key)."""
    from .sweep import load_grid, sweep

    if args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    grid = load_grid(args.config_grid, recordings=args.recordings)  # bad grid: exit 2 before any cluster
    result = sweep(grid, args.out_dir, scheduler=args.scheduler, n_workers=args.workers)
    metrics = [k for k in ("mean_psnr", "mean_ssim", "mean_psnr_gain", "mean_velocity_error", "mean_kernel_ncc",
                           "mean_median_gain", "mean_kernel_size") if result.summary and k in result.summary[0]]
    width = max([len("config")] + [len(s["config"]) for s in result.summary])
    print(f"{'config':<{width}}  {'n':>4}  " + "  ".join(f"{m[5:]:>14}" for m in metrics))
    for s in result.summary:
        print(f"{s['config']:<{width}}  {s['n']:>4}  " + "  ".join(f"{s[m]:>14.4f}" for m in metrics))
    print(f"wrote {result.rows_path} and {result.summary_path} ({result.seconds:.1f} s)")
    if result.failed:
        for what, error in result.failed:
            print(f"jaxdeblur sweep: {what} failed: {error}", file=sys.stderr)
        print(f"jaxdeblur sweep: {len(result.failed)} task(s) failed (listed in {result.rows_path})", file=sys.stderr)
        return 1
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from ._bench import format_bench, run_bench
    from .pipeline import write_json

    if min(args.events) < 1000 or args.repeats < 1 or args.windows < 1:
        raise InputError("--events must be at least 1000 each, --repeats and --windows at least 1")
    print("simulating the scene and measuring (the first call of each stage includes compilation) ...")
    result = run_bench(event_counts=args.events, image=args.image, pattern=args.pattern,
                       sensor_size=tuple(args.sensor_size), n_windows=args.windows,
                       deconv=_deconv_method(args),
                       repeats=args.repeats, peers=not args.no_peers)
    print(format_bench(result))
    if args.json is not None:
        write_json(args.json, result)
        print(f"wrote {args.json}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from . import __version__

        print(__version__)
        return 0
    handler: Callable[[argparse.Namespace], int] | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    # Compiled programs persist between runs (JAXDEBLUR_CACHE_DIR moves the cache, "off"
    # disables it): a second run skips the 20 to 60 s compiles of the first, and, with the
    # estimator's traced program kept beside them (`programs/`), its seconds of tracing too.
    from ._compile import enable_compilation_cache, program_cache, program_cache_dir

    cache = enable_compilation_cache()
    try:
        with program_cache(program_cache_dir(cache)):
            return handler(args)
    except (InputError, NotAvailableError) as err:
        print(f"jaxdeblur {args.command}: {_one_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxdeblur {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # an internal error: still one line, no traceback for users
        if os.environ.get("JAXDEBLUR_DEBUG"):
            raise
        print(f"jaxdeblur {args.command}: internal error: {type(err).__name__}: {_one_line(err)}",
              file=sys.stderr)
        return 1


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())


if __name__ == "__main__":
    sys.exit(main())

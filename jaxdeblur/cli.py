"""The `jaxdeblur` command line.

Exit codes (CONTRACT.md): 0 success; 2 bad input or usage, one line on stderr naming the file
and the problem; 1 internal error (set JAXDEBLUR_DEBUG=1 to see its traceback). Heavy imports (JAX) happen inside the subcommand handlers so
that `--help` is instant.
"""

import argparse
import os
import pathlib
import sys
from collections.abc import Callable, Sequence

from ._errors import InputError, NotAvailableError

PATTERNS = ("circle", "wave", "spiral", "line")
DECONV_METHODS = ("cho", "wiener", "hyperlaplacian", "rl")
TIME_UNITS = ("s", "ms", "us", "ns")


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


def _add_deconv_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--deconv", choices=DECONV_METHODS, default="cho",
                   help="non-blind deconvolution method (default: cho, Cho et al. 2011)")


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
    _add_deconv_option(p)
    p.add_argument("--method", choices=("ours", "edi"), default="ours", help="ours (kernel + deconvolution) or EDI")
    p.add_argument("--frame-scale", type=float, default=1.0, metavar="S", help="frame pixels per event pixel")
    p.add_argument("--time-offset", type=float, default=0.0, metavar="DT",
                   help="frame clock minus event clock, in the exposure's unit")
    p.add_argument("--recording", metavar="REC.aedat4", help="deblur every APS frame of a recording")
    p.add_argument("--recordings", metavar="GLOB", help="many recordings on a Dask cluster")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address (default: a local cluster)")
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
    p.add_argument("--kernel", metavar="K.npy", required=True)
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
    p.add_argument("--events-format", choices=("npz", "txt", "h5"), default="npz")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=_cmd_simulate)

    p = sub.add_parser("sweep", help="evaluate a grid of parameters over a dataset")
    p.add_argument("--config-grid", metavar="GRID.json", required=True)
    p.set_defaults(handler=_cmd_sweep)

    p = sub.add_parser("bench", help="run the benchmarks (see benchmarks/)")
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
    from ._simulate import simulate, write_simulation

    print(f"simulating the built-in scene: scikit-image '{DEMO_IMAGE}', {args.pattern} path, 320x240")
    sim = simulate(DEMO_IMAGE, args.pattern, seed=0)
    files = write_simulation(sim, args.out_dir)
    print(f"  {len(sim.events):,} events in {sim.timings['total']:.2f} s; wrote {args.out_dir}/ "
          f"({', '.join(pathlib.Path(f).name for f in files.values())})")
    print("not available yet: kernel estimation from events, deconvolution; "
          "the demo stops after simulating")
    return 0


def _cmd_deblur(args: argparse.Namespace) -> int:
    raise _not_available("jaxdeblur deblur")


def _cmd_kernel(args: argparse.Namespace) -> int:
    raise _not_available("jaxdeblur kernel (kernel estimation)")


def _cmd_deconvolve(args: argparse.Namespace) -> int:
    raise _not_available("jaxdeblur deconvolve")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ._simulate import simulate, write_simulation
    from .io import read_image

    # a file if there is one, else a scikit-image sample name (simulate() checks the name)
    source = read_image(args.image)[0] if pathlib.Path(args.image).exists() else args.image
    noise = dict(threshold_sigma=0.03, background_rate=20.0, hot_pixels=5) if args.noise else {}
    sim = simulate(source, args.pattern, sensor_size=tuple(args.sensor_size), exposure=args.exposure,
                   blur_length=args.blur_length, contrast_threshold=args.threshold,
                   frame_noise=args.frame_noise, seed=args.seed, **noise)
    files = write_simulation(sim, args.out_dir, events_format=args.events_format)
    print(f"{len(sim.events):,} events, exposure [{sim.t_begin}, {sim.t_end}] s; wrote "
          + ", ".join(files.values()))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    raise _not_available("jaxdeblur sweep (parameter grids over datasets)")


def _cmd_bench(args: argparse.Namespace) -> int:
    raise _not_available("jaxdeblur bench (run `python benchmarks/<name>.py` instead)")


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
    try:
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

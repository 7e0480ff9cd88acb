"""Diagnostic figures (matplotlib, Agg backend): what a person would rather look at than read."""

import pathlib

import numpy as np

from ._events import Events
from ._status import FrameStatus


def warped_event_image(events: Events, t_ref: float, velocity: np.ndarray) -> np.ndarray:
    """Polarity image of events warped to `t_ref` (s) at `velocity` (px/s), nearest pixel.

    `[height, width]` float: each event moves to `x_k + (t_ref - t_k) v` (eq. 1).
    """
    w, h = events.sensor_size
    dt = t_ref - events.t
    x = np.rint(events.x + dt * velocity[0]).astype(np.int64)
    y = np.rint(events.y + dt * velocity[1]).astype(np.int64)
    ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    img = np.zeros((h, w), np.float32)
    np.add.at(img, (y[ok], x[ok]), events.p[ok].astype(np.float32))
    return img


def draw_kernel_field(ax, frame: np.ndarray, field) -> None:
    """The kernel field's kernels drawn over the (dimmed) frame, each at its region's centre,
    magnified to fill most of its cell (brightest = the kernel's peak)."""
    from matplotlib.colors import to_rgba

    grey = frame if frame.ndim == 2 else frame.mean(axis=2)
    ax.imshow(0.35 * np.clip(grey, 0, 1), cmap="gray", vmin=0, vmax=1)
    w, h = field.sensor_size
    gx, gy = field.grid
    half = 0.45 * min(w / gx, h / gy)
    colour = np.array(to_rgba("gold"))
    for j in range(gy):
        for i in range(gx):
            k = field.kernels[j, i]
            rgba = np.broadcast_to(colour, k.shape + (4,)).copy()
            rgba[..., 3] = k / max(float(k.max()), 1e-12)
            cx, cy = field.centres[j, i]
            ax.imshow(rgba, extent=(cx - half, cx + half, cy + half, cy - half), interpolation="nearest")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(f"kernel field {gx}x{gy} ({field.model}; each kernel magnified in its cell)", fontsize=9)
    ax.set_axis_off()


def field_comparison_figure(path, panels: list[tuple[str, np.ndarray]], field) -> None:
    """Frames side by side (`(title, image)` each), then the kernel field over the first.
    Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_write

    fig, axes = plt.subplots(1, len(panels) + 1, figsize=(4.2 * (len(panels) + 1), 3.6), layout="constrained")
    for ax, (title, img) in zip(axes, panels):
        ax.imshow(np.clip(img, 0, 1), cmap="gray", vmin=0, vmax=1)
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    draw_kernel_field(axes[-1], panels[0][1], field)
    with atomic_write(path) as tmp:
        fig.savefig(tmp, format=pathlib.Path(path).suffix.lstrip(".") or "png", dpi=80)
    plt.close(fig)


def deblur_figure(path, frame: np.ndarray, result, events: Events) -> None:
    """Blurred, deblurred, kernel (or the kernel field over the frame), velocities with the
    fitted curve, and one window's image of warped events at zero and at the estimated velocity
    (at the frame centre for a spatially varying model). Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_write

    est = result.kernel_estimate
    grey = dict(cmap="gray", vmin=0, vmax=1)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), layout="constrained")
    axes[0, 0].imshow(frame, **grey)
    axes[0, 0].set_title("blurred input")
    axes[0, 1].imshow(np.clip(result.image, 0, 1), **grey)
    axes[0, 1].set_title("deblurred" if result.status == FrameStatus.DEBLURRED else "passed through: no measurable motion")
    if est is not None and est.field is not None:
        draw_kernel_field(axes[0, 2], frame, est.field)
    elif result.kernel is not None:
        k = result.kernel
        r = k.shape[0] // 2
        axes[0, 2].imshow(k, cmap="magma", extent=(-r - 0.5, r + 0.5, r + 0.5, -r - 0.5))
        axes[0, 2].set_title(f"kernel {k.shape[0]}x{k.shape[1]} (px from centre)")
    for ax in axes[0]:
        if ax is not axes[0, 2]:
            ax.set_axis_off()
    if est is not None:
        t_mid = 0.5 * (est.t_begin + est.t_end)
        ms = lambda t: (np.asarray(t) - t_mid) * 1e3  # noqa: E731
        tt, dd = est.trajectory.times, est.trajectory.displacements
        fitted = np.gradient(dd, tt, axis=0) if len(tt) > 1 else np.zeros_like(dd)
        ax = axes[1, 0]
        for c, (name, colour) in enumerate((("vx", "tab:blue"), ("vy", "tab:orange"))):
            ax.plot(ms(tt), fitted[:, c], color=colour, label=f"{name} fitted")
            ax.plot(ms(est.window_times), est.velocities[:, c], "o", color=colour, label=f"{name} windows")
        # windows whose velocity was interpolated from neighbours rather than solved
        bad = np.array([n in ("too_few_events", "solver_failed", "nonfinite") for n in est.result_names])
        if bad.any():
            for c in range(2):
                ax.plot(ms(est.window_times[bad]), est.velocities[bad, c], "x", color="red",
                        label="interpolated" if c == 0 else None)
        ax.set_xlabel("time from mid-exposure (ms)")
        ax.set_ylabel("content velocity (px/s)")
        ax.legend(fontsize=7)
        ax.set_title("velocity per window and the quadratic fit")
        if est.joint is not None:
            # The joint route: the fitted spline's velocity (above), its knots, its contrast
            # against the per-window route's start.
            j = est.joint
            for tk in j.knot_times[3:-3]:
                ax.axvline(ms(tk), color="0.8", lw=0.8, zorder=0)
            check = "" if j.lag_check_gain is None else f", lag-corrected {100 * j.lag_check_gain:+.1f} %"
            ax.set_title(f"joint spline K={j.n_control} ({j.reason['limited_by']}); contrast "
                         f"{j.contrast_start:.3f} -> {j.contrast_fit:.3f}{check}"
                         + ("" if j.kept else " (start kept)"), fontsize=9)
        i = len(est.window_times) // 2
        ti, half = est.window_times[i], 0.5 * est.window_length
        window = events.time_slice(ti - half, ti + half)
        for ax, v, title in (
            (axes[1, 1], np.zeros(2), "window %d: events at zero velocity" % i),
            (axes[1, 2], est.velocities[i], "warped at (%.0f, %.0f) px/s" % tuple(est.velocities[i])),
        ):
            img = warped_event_image(window, ti, v)
            lim = max(np.percentile(np.abs(img), 99.5), 1e-6)
            ax.imshow(img, cmap="bwr", vmin=-lim, vmax=lim)
            ax.set_title(title)
            ax.set_axis_off()
    else:
        for ax in axes[1]:
            ax.set_axis_off()
    with atomic_write(path) as tmp:
        fig.savefig(tmp, format=pathlib.Path(path).suffix.lstrip(".") or "png", dpi=90)
    plt.close(fig)

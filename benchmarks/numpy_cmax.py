"""A plain numpy/SciPy contrast-maximisation peer for `kernel_estimation.py`.

One translational (2-DoF) fit per window, the textbook way, with the same conventions as
jaxdeblur (content velocity; warp to the window centre `x' = x - (t - t_ref) v`, eq. 1):

- image of warped events by bilinear voting (`np.bincount` on the 4 neighbouring pixels),
  polarity-weighted, on a canvas with a border, then `scipy.ndimage.gaussian_filter`;
- objective: variance of that image (maximised); analytic gradient (the adjoint of bilinear
  voting is bilinear sampling of the smoothed, centred image);
- unknown: the displacement over the window `u = v T` px (time normalised to [-1/2, 1/2]);
- seeded +-0.5 px sub-pixel jitter of the integer coordinates (without it the variance has a
  cusp at zero displacement, docs/algorithms.md section 2);
- start: an exhaustive grid of displacements on a 1/4-resolution image, then
  `scipy.optimize.minimize(method="L-BFGS-B", jac=True)`.

No JAX. Run on its own for a quick check: `python benchmarks/numpy_cmax.py`.
"""

import time

import numpy as np
import scipy.ndimage
import scipy.optimize


def _vote(xc, yc, w, shape):
    h, wd = shape
    x0 = np.floor(xc)
    y0 = np.floor(yc)
    fx = xc - x0
    fy = yc - y0
    i = x0.astype(np.int64)
    j = y0.astype(np.int64)
    ok = (i >= 0) & (i <= wd - 2) & (j >= 0) & (j <= h - 2)
    i, j, fx, fy, w = i[ok], j[ok], fx[ok], fy[ok], w[ok]
    idx = j * wd + i
    img = np.bincount(idx, w * (1 - fx) * (1 - fy), minlength=h * wd)
    img += np.bincount(idx + 1, w * fx * (1 - fy), minlength=h * wd)
    img += np.bincount(idx + wd, w * (1 - fx) * fy, minlength=h * wd)
    img += np.bincount(idx + wd + 1, w * fx * fy, minlength=h * wd)
    return img.reshape(h, wd), (ok, idx, fx, fy)


def _sample_gradient(a, corners, shape):
    """d/dx and d/dy of the bilinear interpolation of image `a` at the voted events."""
    ok, idx, fx, fy = corners
    flat = a.ravel()
    wd = shape[1]
    g00, g10, g01, g11 = flat[idx], flat[idx + 1], flat[idx + wd], flat[idx + wd + 1]
    gx = (1 - fy) * (g10 - g00) + fy * (g11 - g01)
    gy = (1 - fx) * (g01 - g00) + fx * (g11 - g10)
    return ok, gx, gy


class Window:
    """One window's events, jittered, normalised: positions px, `s = (t - t_ref) / T`."""

    def __init__(self, x, y, t, p, t_ref, length, sensor_size, *, max_disp, seed=0):
        rng = np.random.default_rng(seed)
        self.x = x + rng.uniform(-0.5, 0.5, x.shape)
        self.y = y + rng.uniform(-0.5, 0.5, y.shape)
        self.s = (t - t_ref) / length
        self.w = p.astype(np.float64)
        self.length = length
        w, h = sensor_size
        self.pad = int(np.ceil(max_disp / 2)) + 8
        self.shape = (h + 2 * self.pad, w + 2 * self.pad)

    def loss_and_grad(self, u, sigma=1.0):
        xc = self.x - self.s * u[0] + self.pad
        yc = self.y - self.s * u[1] + self.pad
        img, corners = _vote(xc, yc, self.w, self.shape)
        b = scipy.ndimage.gaussian_filter(img, sigma, mode="constant", truncate=3.0)
        d = b - b.mean()
        z = max(float(np.sum(self.w**2)), 1.0)
        f = -np.sum(d * d) / z
        # d f / d img = -(2 / z) G^T d (G symmetric), then bilinear sampling at the events.
        a = scipy.ndimage.gaussian_filter(d, sigma, mode="constant", truncate=3.0) * (-2.0 / z)
        ok, gx, gy = _sample_gradient(a, corners, self.shape)
        s, w = self.s[ok], self.w[ok]
        grad = np.array([-np.sum(w * gx * s), -np.sum(w * gy * s)])
        return f, grad

    def grid_start(self, max_disp, step=2.0, scale=4, sigma=1.0, n_events=4096):
        """Exhaustive grid of displacements (px) on a 1/scale image with a strided subset."""
        k = max(1, len(self.x) // n_events)
        x, y, s, w = self.x[::k] / scale, self.y[::k] / scale, self.s[::k], self.w[::k]
        pad = self.pad // scale + 4
        shape = (self.shape[0] // scale + 2 * pad, self.shape[1] // scale + 2 * pad)
        offs = np.arange(-max_disp, max_disp + 1e-9, step)
        best, best_f = np.zeros(2), np.inf
        for ux in offs:
            for uy in offs:
                img, _ = _vote(x - s * ux / scale + pad, y - s * uy / scale + pad, w, shape)
                b = scipy.ndimage.gaussian_filter(img, sigma, mode="constant", truncate=3.0)
                f = -np.var(b)
                if f < best_f:
                    best, best_f = np.array([ux, uy]), f
        return best


def cmax_window(window: Window, *, max_disp=24.0, sigma=1.0, max_iter=50):
    """Velocity px/s of one window, and the number of objective evaluations."""
    u0 = window.grid_start(max_disp)
    res = scipy.optimize.minimize(
        window.loss_and_grad, u0, args=(sigma,), jac=True, method="L-BFGS-B",
        options={"maxiter": max_iter},
    )
    return res.x / window.length, int(res.nfev)


def cmax_windows(events, t_begin, t_end, n_windows, *, window_length=1.0, max_disp=24.0,
                 seed=0, max_events=None):
    """Per-window velocities `[N, 2]` px/s for the exposure, jaxdeblur's windows (eqs. 3-4)."""
    d = (t_end - t_begin) / n_windows
    length = window_length * d
    times = t_begin + (np.arange(n_windows) + 0.5) * d
    rng = np.random.default_rng(seed)
    out = np.zeros((n_windows, 2))
    for i, tc in enumerate(times):
        lo, hi = np.searchsorted(events.t, [tc - length / 2, tc + length / 2])
        idx = np.arange(lo, hi)
        if max_events is not None and idx.size > max_events:
            idx = np.sort(rng.choice(idx, max_events, replace=False))
        win = Window(events.x[idx].astype(np.float64), events.y[idx].astype(np.float64),
                     events.t[idx], events.p[idx], tc, length, events.sensor_size,
                     max_disp=max_disp, seed=seed + i)
        out[i], _ = cmax_window(win, max_disp=max_disp)
    return times, out


if __name__ == "__main__":
    from jaxdeblur import simulate

    sim = simulate("camera", "line", blur_length=40.0, seed=0)
    t0 = time.perf_counter()
    times, v = cmax_windows(sim.events, sim.t_begin, sim.t_end, 8)
    dt = time.perf_counter() - t0
    truth = sim.velocity(times)
    err = np.linalg.norm(v - truth, axis=1) / np.linalg.norm(truth, axis=1)
    print(f"numpy CMax, 8 windows: {dt:.2f} s, median velocity error {100 * np.median(err):.2f} %")
